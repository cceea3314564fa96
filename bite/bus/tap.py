"""A read-only view of one mission's traffic, for monitors and recorders.

A :class:`Tap` opens its own Zenoh session (normally a client of the team's router), subscribes to
everything under ``bite/<mission>/`` and to the robots' liveliness tokens, and yields each sample
as an :class:`Event`: the key it came on, when it arrived, and the decoded message (or, for
liveliness, ``joined``/``left``). It never publishes and declares no liveliness token, so in lab
mode it only needs an ACL rule that lets it subscribe.

Payloads that do not decode (unknown type, too big, garbage) are counted in :attr:`Tap.malformed`
and dropped. The queue into the event loop is bounded (``capacity``); when a consumer falls behind,
the oldest events are dropped and counted in :attr:`Tap.overflow`, so a slow page never stalls the
session.
"""

from __future__ import annotations

import asyncio
import collections
import time
from collections.abc import AsyncIterator
from dataclasses import dataclass
from typing import Any, Literal

import zenoh

from ..errors import WireError
from .bridge import Bridge, Received
from .keyexpr import Keys
from .messages import Codec, Message
from .session import BusConfig, close_session, open_session

__all__ = ["Event", "Tap"]

EventKind = Literal["message", "joined", "left"]


@dataclass(frozen=True, slots=True)
class Event:
    """One thing seen on a mission's keys.

    ``t`` is the wall-clock time of arrival (``time.time()``); ``robot`` is the robot chunk of
    the key (the sender of a message, the owner of a liveliness token).
    """

    t: float
    key: str
    kind: EventKind
    robot: str
    message: Message | None = None


class Tap:
    """Subscribes to one mission and yields its :class:`Event` s (use ``async with``)."""

    def __init__(self, mission: str, config: BusConfig, *, capacity: int = 65536) -> None:
        self.keys = Keys(mission)
        self.config = config
        self.codec = Codec()
        self.malformed = 0
        self.overflow = 0
        self.received = 0
        self._capacity = capacity
        self._events: collections.deque[Event] = collections.deque()
        self._ready = asyncio.Event()
        self._session: zenoh.Session | None = None
        self._handles: list[Any] = []
        self._bridges: list[Bridge] = []

    async def __aenter__(self) -> Tap:
        await self.start()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    async def start(self) -> None:
        """Open the session and subscribe; :class:`~bite.errors.PeerLostError` if it cannot open."""
        from ..interactions import load_builtins

        load_builtins()  # registers every built-in protocol's message types

        loop = asyncio.get_running_loop()
        self._session = await asyncio.to_thread(open_session, self.config)
        data = self._session.declare_subscriber(self.keys.mission_all(), zenoh.handlers.FifoChannel(4096))
        alive = self._session.liveliness().declare_subscriber(
            self.keys.alive_all(), zenoh.handlers.FifoChannel(256), history=True
        )
        self._handles = [data, alive]
        self._bridges = [
            Bridge(loop, data.handler, self._on_data, "tap"),
            Bridge(loop, alive.handler, self._on_alive, "tap-alive"),
        ]
        for b in self._bridges:
            b.start()

    async def close(self) -> None:
        """Undeclare and close the session (idempotent)."""
        for h in self._handles:
            try:
                h.undeclare()
            except zenoh.ZError:
                pass
        self._handles = []
        for b in self._bridges:
            await asyncio.to_thread(b.join)
        self._bridges = []
        if self._session is not None:
            session, self._session = self._session, None
            await asyncio.to_thread(close_session, session)

    def _push(self, event: Event) -> None:
        if len(self._events) >= self._capacity:
            self._events.popleft()
            self.overflow += 1
        self._events.append(event)
        self._ready.set()

    def _on_data(self, batch: list[Received]) -> None:
        now = time.time()
        for key, payload, is_delete, _ in batch:
            if is_delete:
                continue
            self.received += 1
            try:
                msg = self.codec.decode(payload)
            except WireError:
                self.malformed += 1
                continue
            self._push(Event(now, key, "message", self.keys.robot_of(key) or msg.sender, msg))

    def _on_alive(self, batch: list[Received]) -> None:
        now = time.time()
        for key, _payload, is_delete, _ in batch:
            robot = self.keys.robot_of(key) or ""
            self._push(Event(now, key, "left" if is_delete else "joined", robot))

    def drain(self) -> list[Event]:
        """Take the events received but not yielded yet (after :meth:`close`: all that arrived)."""
        out = list(self._events)
        self._events.clear()
        return out

    async def events(self) -> AsyncIterator[Event]:
        """Every event from now on, in arrival order, until cancelled."""
        while True:
            while self._events:
                yield self._events.popleft()
            self._ready.clear()
            await self._ready.wait()
