"""Where the bus's two sides meet: what a robot's bus tells its owner, counts, and is called on.

The bus is two sides:

- the **session side** (a :class:`Carrier`): what one zenoh session serves, the subscriptions it
  declares and the puts it makes. A bus of its own (:class:`~bite.bus.own.OwnSession`) or the
  process's :class:`~bite.bus.hub.Hub`, which several robots' buses share;
- the **member side** (a :class:`Member`, implemented by :class:`~bite.bus.Bus`): one robot's
  dispatch by decision instance, its pending messages, rounds, resend log and channels.

They meet here and nowhere else: a carrier calls a member only through :class:`Member`, and
the member's helpers (:mod:`~bite.bus.channel`, :mod:`~bite.bus.liveliness`) too; a member
calls its carrier only through :class:`Carrier`. What the bus tells the agent that owns it
goes through one :class:`BusEvents`, given when the bus is made.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Protocol

if TYPE_CHECKING:
    import zenoh

    from .bridge import Received
    from .hub import Run
    from .keyexpr import Keys, TeamKey
    from .membership import Membership
    from .messages import AlarmMessage, Codec, Commits, Inform, Message, RobotState
    from .rounds import Rounds
    from .session import BusConfig

__all__ = ["BusCounters", "BusEvents", "Carrier", "Member"]


def _nothing(*_: object) -> None:
    return None


@dataclass(frozen=True)
class BusEvents:
    """What a bus tells the agent that owns it (each hook called on the event loop; a hook left
    out does nothing). Given once, when the bus is made.

    - ``inform(subteam, message)``: a teammate's facts (the part not older than what came before);
    - ``alarm(message)``: a teammate's interrupt alarm or acknowledgement (:mod:`bite.bus.alarms`);
    - ``state(state)``: a robot's state, when the bus watches states;
    - ``commits(message)``: what a teammate committed lately, meant for this robot (it compares
      them with its own commits), when the bus watches states;
    - ``mark(robot, kind, value)``: a teammate's mark (:meth:`~bite.bus.Bus.mark`), when the bus
      watches states: what a robot tells the whole team about itself (which spec it runs, how it
      ended);
    - ``duplicate(earlier)``: another agent claimed this robot id earlier (this one must stop);
    - ``cut_off(on)``: this client lost its router (True), or has it back and knows who left (False);
    - ``vanish(robot)``: a teammate's token vanished, before it settles (it may come back at once);
    - ``link_lost()``: zenoh closed this client's link to its router (it may reconnect at once).
    """

    inform: Callable[[str, Inform], None] = _nothing
    alarm: Callable[[AlarmMessage], None] = _nothing
    state: Callable[[RobotState], None] = _nothing
    mark: Callable[[str, str, str], None] = _nothing
    commits: Callable[[Commits], None] = _nothing
    duplicate: Callable[[str], None] = _nothing
    cut_off: Callable[[bool], None] = _nothing
    vanish: Callable[[str], None] = _nothing
    link_lost: Callable[[], None] = _nothing


@dataclass
class BusCounters:
    """What went through the bus (readable at any time)."""

    sent: int = 0  # coordination traffic: decisions and informs
    sent_bytes: int = 0
    state_sent: int = 0  # monitoring traffic: robot states
    state_bytes: int = 0
    received: int = 0  # every message decoded (team traffic and states)
    state_received: int = 0  # of which robot states
    state_final: int = 0  # of which final states (done, failed, stopped)
    marks_received: int = 0  # teammates' marks (liveliness tokens: which spec, how it ended)
    commits_received: int = 0  # teammates' Commits messages meant for this robot
    malformed: int = 0
    spoofed: int = 0
    late: int = 0
    evicted: int = 0
    overflow: int = 0
    resent: int = 0  # copies this robot put again after a teammate came back
    duplicates: int = 0  # copies received again that were already here (dropped)
    stale: int = 0  # facts of an inform that came late, under a newer value from the same sender
    errors: int = 0  # messages whose handling raised (counted, logged, skipped)
    unheard: int = 0  # puts skipped while no subscriber matched (decision records; still counted as sent)
    from_dropped: int = 0  # team messages from a robot dropped for the mission (ignored)
    members_dropped: int = 0  # liveliness events the relay dropped (the loop lagged); membership asked anew
    scopes: int = 0  # subteam scopes subscribed to (each time this robot joined one)
    replayed: int = 0  # messages a teammate sent before this robot subscribed, asked for and received
    replies: int = 0  # messages this robot sent again to a new member of a subteam that asked
    by_tag: dict[str, int] = field(default_factory=dict)  # coordination messages sent, by type
    received_by_tag: dict[str, int] = field(default_factory=dict)  # decision messages decoded, by type


class Member(Protocol):
    """One robot's side of the bus, as its carrier and its helpers see it."""

    robot: str
    me: str  # the robot's key chunk: its inbox, its own keys
    mission: str
    config: BusConfig
    keys: Keys
    codec: Codec
    counters: BusCounters
    membership: Membership
    rounds: Rounds
    events: BusEvents

    def on_team(self, batch: list[Received]) -> None:
        """Team traffic off the wire (one call per batch, on the loop)."""

    def take(self, parsed: TeamKey, msg: Message, key: str, payload: bytes, extra: bytes | None) -> None:
        """A message another member of the same hub sent, parsed and decoded once for all."""

    def take_run(self, run: Run) -> int:
        """A run of messages members of the same hub sent to all; how many this member took."""

    def on_states(self, batch: list[Received]) -> None:
        """Robot states off the wire (one call per batch, on the loop)."""

    def members_changed(self) -> None:
        """Membership changed: every open channel hears it."""

    def resend(self, since: float) -> int:
        """Put again what this robot sent since monotonic time ``since``; how many."""

    def replay(self, key: str) -> list[tuple[str, bytes, bytes | None]]:
        """What this robot sent lately under key expression ``key`` (for a new member that asks):
        key, payload and attachment, marked as copies sent again."""


class Carrier(Protocol):
    """The session side of one or more robots' buses."""

    @property
    def session(self) -> zenoh.Session:
        """The open zenoh session (ClosedError when there is none)."""

    def attach(self, member: Member) -> None:
        """Serve ``member``: its inbox and the team scope (DuplicateRobotError if its robot is served)."""

    def scope(self, member: Member, subteams: Iterable[str]) -> list[str]:
        """Make ``member``'s subscriptions the subteams it belongs to now; the subteams added."""

    def watch_states(self, member: Member, *, every: bool = False) -> None:
        """``member`` hears the states published for its subteams (``every``: every robot's, as a
        monitor), through :meth:`Member.on_states`."""

    def put(
        self,
        member: Member,
        key: str,
        data: bytes,
        *,
        high: bool,
        remote: bool,
        attachment: bytes | None,
        fixed: bool,
        unheard: bool,
        express: bool = False,
    ) -> None:
        """Put ``data`` under ``key`` for ``member`` (``express``: at once, not batched; ClosedError
        if the session refuses)."""

    def holds(self, robots: set[str]) -> bool:
        """Whether every one of ``robots`` is served here (their traffic never crosses zenoh's thread)."""

    async def release(self, member: Member) -> None:
        """``member`` is done: undeclare its entities; close the session when it was the last."""
