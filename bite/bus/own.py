"""A robot's own zenoh session: the session side of a bus that shares none (:class:`OwnSession`).

What it declares for its one member follows the member's subteams (:meth:`OwnSession.scope`):
for each subteam the robot belongs to now, a subscriber of what is sent to all of it and of the
facts told to it, the states published for it (when the member watches states), and a queryable
that answers a new member's question for what was sent there lately (:mod:`bite.bus.replay`);
besides, one subscriber of its own inbox in every subteam. Everything it hears reaches the loop
through one relay (:class:`~bite.bus.bridge.Relay`), the team traffic sorted into rounds first.
"""

from __future__ import annotations

import asyncio
from collections.abc import Iterable
from typing import Any

import structlog
import zenoh

from ..errors import ClosedError
from .bridge import Relay, direct
from .port import Member
from .publishers import Publishers
from .replay import Replay
from .session import close_session

__all__ = ["OwnSession"]

_log = structlog.get_logger("bite.bus")


class OwnSession:
    """One member's session, its subscriptions and its puts (on the loop thread)."""

    def __init__(self, loop: asyncio.AbstractEventLoop, session: zenoh.Session) -> None:
        self.loop = loop
        self._session: zenoh.Session | None = session
        self.publishers = Publishers(session)
        self._team: Relay | None = None
        self._states: Relay | None = None
        self._all_states = False
        self._every: Any = None  # the one subscriber of every robot's state (a monitor's, a joining robot's)
        self._state_subs: dict[str, Any] = {}  # subteam -> the subscriber of the states published for it
        self._inbox: Any = None
        self._scopes: dict[str, list[Any]] = {}  # subteam -> its subscribers and queryable
        self._replay: Replay | None = None

    @property
    def session(self) -> zenoh.Session:
        if self._session is None:
            raise ClosedError("the bus is closed")
        return self._session

    @property
    def replay(self) -> Replay | None:
        """The questions this session's member asks and the queryables that answer its teammates'."""
        return self._replay

    def attach(self, member: Member) -> None:
        self._team = Relay(self.loop, member.on_team, sort=member.rounds.sort, on_drop=self._overflow(member))
        team = self._team
        self._replay = Replay(self.loop, self.session, member.keys, lambda: (member,), lambda _: team, here=False)
        self._inbox = self.session.declare_subscriber(member.keys.inbox_of(member.robot), self._team)

    @staticmethod
    def _overflow(member: Member) -> Any:
        def dropped(n: int) -> None:
            member.counters.overflow += n

        return dropped

    def scope(self, member: Member, subteams: Iterable[str]) -> list[str]:
        want = list(dict.fromkeys(subteams))
        added = [s for s in want if s not in self._scopes]
        for s in [s for s in self._scopes if s not in want]:
            _undeclare(*self._scopes.pop(s))
            if s in self._state_subs:
                _undeclare(self._state_subs.pop(s))
        assert self._team is not None and self._replay is not None
        for s in added:
            entities = [self.session.declare_subscriber(k, self._team) for k in member.keys.scope(s)]
            if self._states is not None and not self._all_states:
                self._state_subs[s] = self.session.declare_subscriber(member.keys.states_of(s), direct(self._states))
            entities.append(self._replay.answer(s))
            self._scopes[s] = entities
        for s in added:
            self._replay.ask(member, s)
        return added

    def watch_states(self, member: Member, *, every: bool = False) -> None:
        """``member`` hears the states published for its subteams (``every``: every robot's, as a
        monitor; droppable: when the loop lags, the oldest go first). Called again, it switches."""
        if self._states is None:
            self._states = Relay(self.loop, member.on_states, max_pending=256, ring=True)
        self._all_states = every
        if every:
            if self._every is None:
                self._every = self.session.declare_subscriber(member.keys.state_all(), self._states)
            _undeclare(*self._state_subs.values())
            self._state_subs.clear()
            return
        for s in self._scopes:  # the subteams' first, then the rest goes: a state may come twice, none is lost
            if s not in self._state_subs:
                self._state_subs[s] = self.session.declare_subscriber(member.keys.states_of(s), direct(self._states))
        if self._every is not None:
            _undeclare(self._every)
            self._every = None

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
        self.publishers.put(
            key, data, high=high, remote=remote, attachment=attachment, fixed=fixed, unheard=unheard, express=express
        )
        member.counters.unheard = self.publishers.unheard

    def holds(self, robots: set[str]) -> bool:
        return False

    async def release(self, member: Member) -> None:
        session, self._session = self._session, None
        if session is None:
            return
        self.publishers.close()
        if self._replay is not None:
            self._replay.close()
        for entities in self._scopes.values():
            _undeclare(*entities)
        _undeclare(*self._state_subs.values())
        self._scopes.clear()
        self._state_subs.clear()
        _undeclare(*(e for e in (self._inbox, self._every) if e is not None))
        await asyncio.to_thread(close_session, session)


def _undeclare(*entities: Any) -> None:
    for e in entities:
        try:
            e.undeclare()
        except zenoh.ZError as exc:
            _log.warning("undeclare_failed", error=str(exc))
