"""One zenoh session for the buses of one process: an in-process team talks in Python.

When one process runs a whole team (``bite run``'s in-process agents, the in-process benchmark),
a session per robot makes zenoh fan every message out to every session of the same interpreter:
with 50 agents, one all-to-all vote is 2,450 callbacks into Python. A :class:`Hub` lets the buses
of one event loop with the same mission and connection settings (``BusConfig(share_session=True)``)
share one session instead:

- the session is opened by the first bus that starts and closed when the last one closes
  (reference counted; :func:`join` and :meth:`Hub.leave`);
- the team traffic the members hear comes in through the hub's subscribers (what is sent to all,
  and one inbox subscriber per member, all with one callback): each sample is converted once and
  routed to its buses (an inbox key to its recipient only, the rest to every member), through each
  bus's own round sorting (:meth:`Rounds.sort`) and ``_on_team``, so pending, dedupe, rounds and
  counters work as with a session of its own; one hand-off to the loop serves every member;
- a member's team put goes to zenoh for other processes only (``Locality.REMOTE``: monitors, taps
  and remote teammates still get it) and, in Python, to the other members that would have heard
  it: queued in send order and handed over by ``loop.call_soon`` (never inside the sender's call),
  each message decoded and checked once for all of them; consecutive messages to all of one
  decision instance and type (a round's votes, put in one turn of the loop) reach each member in
  one call (:class:`Run`, :meth:`Bus._take_run`), and a round whose senders are all members is
  never opened (their messages never arrive on zenoh's thread, so it would hold nothing);
  while no other session subscribes to the team's traffic (zenoh's matching status of a publisher
  that never puts) and every teammate alive is in the hub, it does not go to zenoh at all;
- robot states go the same way for the members that monitor them (``start(monitor_states=True)``):
  one state subscriber per hub, and a member's state reaches the others (and itself, as zenoh
  would deliver it) in Python, with no reader thread per bus woken by every state;
- the members share one key parser and one codec (:mod:`bite.bus.shared`): a message handed to
  49 members is parsed and decoded once;
- everything else stays per bus on the shared session: liveliness tokens (one per robot), the
  liveliness subscribers, claims, transport events; decision records go through zenoh as they
  are. A second bus for a robot already in the hub is refused with
  :class:`~bite.errors.DuplicateRobotError`.

A TLS configuration with a client certificate is never shared: each robot's identity is its own
session, which the router's ACL tells apart. Such a config opens a session of its own (the bus
falls back to today's path: :func:`shares`).
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import threading
from collections.abc import Iterable
from typing import TYPE_CHECKING, Any

import structlog
import zenoh

from ..errors import DuplicateRobotError
from .bridge import Received
from .keyexpr import TeamKey
from .messages import Inform, Message
from .resend import RESENT
from .session import BusConfig, close_session, open_session
from .shared import SharedCodec, SharedKeys

if TYPE_CHECKING:
    from .bus import Bus

__all__ = ["Hub", "Run", "hubs", "join", "shares"]

_log = structlog.get_logger("bite.bus.hub")

MAX_PENDING = 4096  # per member: what waits for the loop beyond this is dropped (a callback cannot block)

_Key = tuple[int, str, tuple[Any, ...]]
_hubs: dict[_Key, Hub] = {}


def shares(config: BusConfig) -> bool:
    """True when a bus of ``config`` joins a hub: asked for, and no per-robot certificate."""
    return config.share_session and "transport/link/tls/connect_certificate" not in config.extra


def _settings(c: BusConfig) -> tuple[Any, ...]:
    """What makes two configs open the same session (``extra`` is a dict: not hashable as it is)."""
    extra = json.dumps(dict(c.extra), sort_keys=True, default=str)
    return (c.mode, c.connect, c.listen, c.multicast, c.lease_ms, c.config_file, extra)


def hubs() -> int:
    """How many hubs are open in this process (for tests and diagnostics)."""
    return len(_hubs)


async def join(mission: str, config: BusConfig) -> Hub:
    """The hub of this loop for ``mission`` and ``config``, its session opened by the first caller
    (in a thread; errors of opening reach every caller waiting for it). Pair with :meth:`Hub.leave`."""
    loop = asyncio.get_running_loop()
    key = (id(loop), mission, _settings(config))  # the hub holds its loop: the id is not reused
    hub = _hubs.get(key)
    if hub is None:
        hub = _hubs[key] = Hub(loop, key, config)
    hub.refs += 1
    opened = False
    try:
        async with hub.opening:
            if hub.session is None:
                hub.session = await asyncio.to_thread(open_session, config)
                _log.info("hub_opened", mission=mission, endpoints=list(config.connect))
        opened = True
    finally:
        if not opened:  # it failed, or this caller was cancelled waiting: its reference goes
            hub.refs -= 1
            if hub.refs == 0 and hub.session is None and _hubs.get(key) is hub:
                del _hubs[key]
    return hub


class Hub:
    """The shared session of the buses of one loop, mission and config, and the routing among them."""

    def __init__(self, loop: asyncio.AbstractEventLoop, key: _Key, config: BusConfig) -> None:
        self.loop = loop
        self.config = config
        self.refs = 0
        self.opening = asyncio.Lock()
        self.session: zenoh.Session | None = None
        self.keys = SharedKeys(key[1])
        self._codecs: dict[int, SharedCodec] = {}  # by max_bytes
        self._key = key
        self._members: dict[str, Bus] = {}  # key chunk -> bus; replaced whole, read on zenoh's thread
        self._inboxes: dict[str, Any] = {}  # key chunk -> that member's inbox subscriber
        self._shared: list[Any] = []  # the subscribers of what is sent to all
        self._prefix = ""
        self._watchers: dict[str, Bus] = {}  # members that monitor states (key chunk -> bus); replaced whole
        self._states: Any = None  # the one state subscriber
        self._state_root = ""  # bite/<mission>/robot/
        self._lock = threading.Lock()
        self._incoming: dict[Bus, list[Received]] = {}  # team traffic from zenoh, waiting for the loop
        self._incoming_states: dict[Bus, list[Received]] = {}
        self._outgoing: list[tuple[Bus, str, bytes, bytes | None, bool, bool]] = []  # members' puts, in order
        self._robots: frozenset[str] = frozenset()  # the members' robot ids
        self._probe: Any = None  # a publisher on the team's keys that never puts: who listens afar
        self._listener: Any = None
        self._afar = True  # some other session subscribes to team traffic (assumed until zenoh says)
        self._afar_said = False
        self.kept_home = 0  # team puts not sent to zenoh, no one outside this process hearing them
        self.remote = 0  # samples that came in from zenoh
        self.local = 0  # deliveries made in Python from one member to another
        self.dropped = 0

    def codec(self, max_bytes: int) -> SharedCodec:
        """The members' shared codec for messages of at most ``max_bytes``."""
        c = self._codecs.get(max_bytes)
        if c is None:
            c = self._codecs[max_bytes] = SharedCodec(max_bytes)
        return c

    def attach(self, bus: Bus) -> None:
        """Route ``bus``'s team traffic through the hub (its inbox subscriber is declared here)."""
        assert self.session is not None
        me = bus._me
        if me in self._members:
            raise DuplicateRobotError(
                f"robot {bus.robot!r} is already running in mission {bus.mission!r} in this process "
                "(give this one another --robot)"
            )
        send_all, inform, inbox = bus.keys.heard_by(bus.robot)
        if not self._shared:
            self._prefix = bus.keys.team_all()[:-2]  # bite/<mission>/team/
            self._shared = [self.session.declare_subscriber(k, self._on_sample) for k in (send_all, inform)]
            self._watch_afar(bus.keys.team_all())
        self._inboxes[me] = self.session.declare_subscriber(inbox, self._on_sample)
        self._members = {**self._members, me: bus}
        self._robots = self._robots | {bus.robot}

    def _watch_afar(self, team_all: str) -> None:
        """Learn whether any other session subscribes to the team's traffic: a publisher on it that
        never puts, its matching status (zenoh tells it when a subscriber elsewhere appears or goes;
        it settles within milliseconds, so until 0.2 s have passed someone is assumed to listen)."""
        assert self.session is not None
        self._probe = self.session.declare_publisher(team_all, allowed_destination=zenoh.Locality.REMOTE)
        self._listener = self._probe.declare_matching_listener(self._on_matching)
        self.loop.call_later(0.2, self._settle_afar)

    def _on_matching(self, status: Any) -> None:  # on zenoh's thread
        self._afar, self._afar_said = bool(status.matching), True

    def _settle_afar(self) -> None:
        if not self._afar_said and self._probe is not None:
            with contextlib.suppress(zenoh.ZError):
                self._afar = bool(self._probe.matching_status.matching)

    def afar(self, bus: Bus, key: str) -> bool:
        """Whether ``bus``'s put under ``key`` must go to zenoh too: anything but team traffic, and
        team traffic while another session subscribes to it or a teammate ``bus`` counts alive is
        not in this process (a subscriber elsewhere that zenoh has not reported yet)."""
        if not key.startswith(self._prefix) or self._afar or not bus.membership.within(self._robots):
            return True
        self.kept_home += 1
        return False

    def holds(self, robots: set[str]) -> bool:
        """Whether every one of ``robots`` is a member (their puts reach the others from here only)."""
        return robots <= self._robots

    def watch_states(self, bus: Bus) -> None:
        """``bus`` hears every robot's state (its ``_on_states``), through the hub's one subscriber."""
        assert self.session is not None
        if self._states is None:
            self._state_root = bus.keys.state_all().rsplit("/", 2)[0] + "/"
            self._states = self.session.declare_subscriber(bus.keys.state_all(), self._on_state_sample)
        self._watchers = {**self._watchers, bus._me: bus}

    def detach(self, bus: Bus) -> None:
        """Stop routing to ``bus`` (idempotent)."""
        me = bus._me
        if self._members.get(me) is not bus:
            return
        self._members = {k: v for k, v in self._members.items() if k != me}
        self._robots = self._robots - {bus.robot}
        self._watchers = {k: v for k, v in self._watchers.items() if v is not bus}
        sub = self._inboxes.pop(me, None)
        if sub is not None:
            _undeclare(sub)
        with self._lock:
            self._incoming.pop(bus, None)
            self._incoming_states.pop(bus, None)

    async def leave(self, bus: Bus) -> None:
        """``bus`` is done with the session; the last one out closes it (in a thread)."""
        self.detach(bus)
        self.refs -= 1
        if self.refs > 0:
            return
        if _hubs.get(self._key) is self:
            del _hubs[self._key]
        probe = [self._listener, self._probe] if self._probe is not None else []
        for sub in [*probe, *self._shared, *([self._states] if self._states is not None else [])]:
            _undeclare(sub)
        self._shared, self._states, self._probe, self._listener = [], None, None, None
        session, self.session = self.session, None
        if session is not None:
            await asyncio.to_thread(close_session, session)
            _log.info(
                "hub_closed", mission=self._key[1], remote=self.remote, local=self.local, kept_home=self.kept_home
            )

    # -- from zenoh (on its thread) -----------------------------------------------------------

    def _on_state_sample(self, sample: zenoh.Sample) -> None:
        item: Received = (str(sample.key_expr), sample.payload.to_bytes(), sample.kind == zenoh.SampleKind.DELETE, None)
        with self._lock:
            first = not self._incoming and not self._incoming_states
            for bus in self._watchers.values():
                held = self._incoming_states.setdefault(bus, [])
                if len(held) < MAX_PENDING:  # states are droppable: the newest comes soon
                    held.append(item)
        if first:
            self._wake()

    def _wake(self) -> None:
        try:
            self.loop.call_soon_threadsafe(self._flush_incoming)
        except RuntimeError:
            pass  # the loop is closed

    def _on_sample(self, sample: zenoh.Sample) -> None:
        attached = sample.attachment
        extra = None if attached is None else attached.to_bytes()
        item: Received = (str(sample.key_expr), sample.payload.to_bytes(), False, extra)
        self.remote += 1
        members = self._members
        to = self._recipient(item[0])
        targets = members.values() if to is None else [b for b in (members.get(to),) if b is not None]
        with self._lock:
            first = not self._incoming and not self._incoming_states
            for bus in targets:
                batch = bus.rounds.sort([item]) if bus.rounds else [item]
                if batch:
                    held = self._incoming.setdefault(bus, [])
                    if len(held) >= MAX_PENDING:
                        self.dropped += 1
                        bus._overflowed(1)
                        continue
                    held += batch
            wake = first and bool(self._incoming)
        if wake:
            self._wake()

    def _flush_incoming(self) -> None:
        with self._lock:
            batches, self._incoming = self._incoming, {}
            states, self._incoming_states = self._incoming_states, {}
        for bus, batch in batches.items():
            if self._members.get(bus._me) is bus:
                bus._on_team(batch)
        for bus, batch in states.items():
            if self._watchers.get(bus._me) is bus:
                bus._on_states(batch)

    def _recipient(self, key: str) -> str | None:
        """The recipient chunk of an inbox key (``.../to/<robot>/...``); None for what is sent to all."""
        rest = key[len(self._prefix) :].split("/")  # the shapes of Keys.parse_team: 6 parts for an inbox
        return rest[2] if len(rest) == 6 and rest[1] == "to" else None

    # -- from the members (on the loop) -------------------------------------------------------

    def send(self, bus: Bus, key: str, data: bytes, attachment: bytes | None, remote: bool) -> bool:
        """A member puts ``data`` under ``key``: True for team traffic and states, which the other
        members (and ``bus`` itself unless ``remote``) get from here, so zenoh must carry them to
        other processes only; False for the rest (decision records), left to zenoh."""
        team = bool(self._prefix) and key.startswith(self._prefix)
        state = not team and bool(self._state_root) and key.startswith(self._state_root) and key.endswith("/state")
        if not (team or state):
            return False
        if not self._outgoing:
            self.loop.call_soon(self._flush_outgoing)
        self._outgoing.append((bus, key, data, attachment, remote, team))
        return True

    def _flush_outgoing(self) -> None:
        sent, self._outgoing = self._outgoing, []
        members, watchers = self._members, self._watchers
        states: dict[Bus, list[Received]] = {}
        run: Run | None = None  # consecutive messages to all of one instance and type (a round's)
        for sender, key, data, extra, remote, team in sent:
            if not team:
                for bus in watchers.values():
                    if bus is not sender or not remote:
                        states.setdefault(bus, []).append((key, data, False, extra))
                continue
            item: Received = (key, data, False, extra)
            to = self._recipient(key)
            good = self._decoded(sender, key, data)
            runs = good is not None and to is None and remote and not isinstance(good[1], Inform)
            if good is not None and runs and run is not None and run.joins(sender, good[1]):
                run.add(sender, *good, item)
                continue
            if run is not None:
                self._hand_run(run)
                run = None
            if good is not None and runs:
                run = Run(sender, *good, item)
                continue
            targets = members.values() if to is None else [b for b in (members.get(to),) if b is not None]
            self._hand(sender, item, targets, remote, good)
        if run is not None:
            self._hand_run(run)
        for bus, batch in states.items():
            self.local += len(batch)
            if watchers.get(bus._me) is bus:
                bus._on_states(batch)

    def _decoded(self, sender: Bus, key: str, data: bytes) -> tuple[TeamKey, Message] | None:
        """A member's team message parsed and decoded once for all its recipients; None when it
        is malformed, its sender is not the one its key names, or a codec of the member's own
        raised: each bus's own dispatch then counts it, one message at a time."""
        parsed = self.keys.parse_team(key)
        if parsed is None:
            return None
        try:
            msg = sender.codec.decode(data)
        except Exception:  # WireError, or whatever a member's own codec raises
            return None
        return (parsed, msg) if msg.sender == parsed.robot else None

    def _hand_run(self, run: Run) -> None:
        """A run of messages to every member: each takes it whole (its own messages left out)."""
        for bus in self._members.values():
            self.local += bus._take_run(run)

    def _hand(
        self, sender: Bus, item: Received, targets: Iterable[Bus], remote: bool, good: tuple[TeamKey, Message] | None
    ) -> None:
        """One member's team message (``good``: as :meth:`_decoded` made it) to the members it is
        for, in Python. No round sorting: this runs on the loop, so a round's messages put in one
        turn of it reach their receivers together anyway; each one still strikes its sender off
        its receiver's round (:meth:`Rounds.passed`)."""
        key, data, _, extra = item
        for bus in targets:
            if bus is sender and remote:
                continue
            self.local += 1
            if good is None or bus.codec is not sender.codec or (good[0].to and good[0].to != bus._me):
                bus._on_team([item])
            else:
                bus._take(*good, key, data, extra)


class Run:
    """Consecutive messages that members sent to all, of one decision instance and one type
    (typically a round: every member's vote), each decoded once, handed to every member in one
    call (:meth:`Bus._take_run`) instead of one per message and member."""

    __slots__ = ("codec", "digests", "instance", "items", "keys", "msgs", "of", "pairs", "resent", "tag", "type")

    def __init__(self, sender: Bus, parsed: TeamKey, msg: Message, item: Received) -> None:
        self.instance = msg.instance
        self.type = type(msg)
        self.tag = str(self.type.__struct_config__.tag)
        self.codec = sender.codec
        self.of: dict[Bus, list[int]] = {}  # the indices of each sender's messages
        self.msgs: list[Message] = []
        self.keys: list[TeamKey] = []  # each message's key, parsed
        self.items: list[Received] = []
        self.pairs: list[tuple[str, str]] = []  # (tag, sender): what the channel has seen
        self.digests: list[int] = []
        self.resent = False
        self.add(sender, parsed, msg, item)

    def joins(self, sender: Bus, msg: Message) -> bool:
        """Whether ``sender``'s ``msg`` continues this run: same instance, type and codec (a member
        with a codec of its own decodes for itself, with its own cap)."""
        return msg.instance == self.instance and type(msg) is self.type and sender.codec is self.codec

    def add(self, sender: Bus, parsed: TeamKey, msg: Message, item: Received) -> None:
        self.of.setdefault(sender, []).append(len(self.msgs))
        self.msgs.append(msg)
        self.keys.append(parsed)
        self.items.append(item)
        self.pairs.append((self.tag, msg.sender))
        self.digests.append(hash(item[1]))
        self.resent |= item[3] == RESENT


def _undeclare(entity: Any) -> None:
    try:
        entity.undeclare()
    except zenoh.ZError as exc:
        _log.warning("undeclare_failed", error=str(exc))
