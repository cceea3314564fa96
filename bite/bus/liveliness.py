"""Who is alive, from zenoh's liveliness tokens: teammates lost, back, and this robot cut off.

Every agent holds a liveliness token under its own ``alive`` key and watches everyone's. What the
tokens say is not taken at face value:

- **A vanished token waits** ``SETTLE`` seconds before its robot counts as lost. Zenoh reports a
  lost router's tokens a few milliseconds before it drops the router from its list, and a lost
  router must not look like lost teammates.
- **Cut off.** When tokens vanish while this client has no router (zenoh closed its link), the
  bus is *cut off*: the robots are held as alive, so decisions made meanwhile see the team they
  would have seen. Once the client is back, a liveliness query (``CONFIRM_DELAY`` apart, at most
  ``CONFIRM_TRIES`` times) says which of the held robots really left.
- **A teammate that comes back** after vanishing gets again what this robot sent since shortly
  before its token vanished (:mod:`bite.bus.resend`; the margin is the lease, after which a cut
  link is noticed, plus a second).
- **Dropped events.** Liveliness events reach the loop through a relay bounded at
  ``ALIVE_PENDING``; when it drops some (the loop lagged behind a burst), the bus asks zenoh who
  is alive and makes membership the answer.
- **An answer is whole only if it lists this robot's own token.** A liveliness query has a time
  limit; an answer cut short by it (a loaded machine) would make everyone it misses vanish, or
  drop held robots that are still there. So an answer without this robot's own token is asked
  again (a few times, ``CONFIRM_DELAY`` apart) and never applied.

:class:`Liveliness` is the bus's part that does this; every change of membership reaches the
bus's open channels (:meth:`~bite.bus.port.Member.members_changed`).
"""

from __future__ import annotations

import asyncio
import contextlib
import time
from typing import TYPE_CHECKING, Any

import structlog
import zenoh

from .bridge import Received

if TYPE_CHECKING:
    from .port import Member

__all__ = ["ALIVE_PENDING", "CONFIRM_DELAY", "CONFIRM_TRIES", "QUERY_TRIES", "SETTLE", "Liveliness"]

_log = structlog.get_logger("bite.bus")

SETTLE = 0.1  # seconds a vanished token waits before it counts (see Liveliness.settled)
CONFIRM_DELAY = 0.3  # seconds after reconnecting before asking who is alive
CONFIRM_TRIES = 100  # bounded: about 30 s of tries (the outage ride-through gives up sooner)
ALIVE_PENDING = 4096  # liveliness events waiting for the loop; beyond, dropped and membership asked anew
QUERY_TRIES = 10  # a membership query whose answer lacks this robot's own token is asked again, this often


class Liveliness:
    """One bus's reading of the team's liveliness tokens (on the loop, but for the two ``*_thread``
    entry points, which zenoh calls)."""

    def __init__(self, bus: Member) -> None:
        self._bus = bus
        self.membership = bus.membership
        self._session: zenoh.Session | None = None  # while the bus is open (bind)
        self._token = False  # the bus holds a liveliness token of its own
        self.cut_off = False  # this client lost its router: membership is held as it was
        self._gone_at: dict[str, float] = {}  # teammates whose token vanished, since when (monotonic)
        self._held: set[str] = set()  # robots whose token vanished while cut off (still counted alive)
        self._leaving: dict[str, None] = {}  # tokens that vanished, applied once zenoh has settled
        self._settle: asyncio.TimerHandle | None = None
        self._confirm: asyncio.Task[None] | None = None
        self._resync: asyncio.Task[None] | None = None  # a membership query after dropped events

    def bind(self, session: zenoh.Session, *, token: bool) -> None:
        """The bus is open on ``session`` (``token``: holding a liveliness token of its own)."""
        self._session, self._token = session, token

    def close(self) -> None:
        """Stop every timer and query under way."""
        self._session = None
        for pending in (self._confirm, self._resync, self._settle):
            if pending is not None:
                pending.cancel()

    # -- from zenoh's threads -------------------------------------------------------------------

    def dropped_thread(self, loop: asyncio.AbstractEventLoop, n: int) -> None:
        """The relay dropped ``n`` liveliness events."""
        with contextlib.suppress(RuntimeError):  # the loop is closed
            loop.call_soon_threadsafe(self.lost_track, n)

    def transport_thread(self, loop: asyncio.AbstractEventLoop, event: Any) -> None:
        """A transport opened or closed; a closed one to a router goes to the loop."""
        if event.kind == zenoh.SampleKind.DELETE and event.transport.whatami == zenoh.WhatAmI.ROUTER:
            with contextlib.suppress(RuntimeError):  # the loop is closed
                loop.call_soon_threadsafe(self._link_lost)

    # -- on the loop ----------------------------------------------------------------------------

    def lost_track(self, n: int) -> None:
        """Liveliness events were dropped (the loop lagged behind a burst): ask zenoh who is alive."""
        bus = self._bus
        bus.counters.members_dropped += n
        _log.warning("liveliness_events_dropped", dropped=n, total=bus.counters.members_dropped)
        if self._resync is None and self._session is not None:
            self._resync = asyncio.get_running_loop().create_task(self._ask_members())

    async def _ask_members(self) -> None:
        """Make membership what a liveliness query says: robots present join, the others vanish."""
        try:
            present = await self._whole_answer(QUERY_TRIES)
        finally:
            self._resync = None
        if present is None or self._session is None:
            return
        now = time.monotonic()
        alive = self.membership.alive()
        for robot in sorted(present - alive):
            self._leaving.pop(robot, None)
            self.membership.update(robot, True)
        for robot in sorted(alive - present):
            self._vanished(robot, now)
        if present != alive:
            self._bus.members_changed()

    async def _whole_answer(self, tries: int, *, wait_first: bool = False) -> set[str] | None:
        """Who a liveliness query finds, asked up to ``tries`` times ``CONFIRM_DELAY`` apart
        (``wait_first``: the first time after that delay too) until an answer is whole: one that
        lists this robot's own token (when it holds one). An answer cut short (the query's time ran
        out on a loaded machine, or this token is not back at the router yet) must not make the team
        vanish, nor a failed query, nor one asked while this client has no router. None: no whole
        answer came."""
        bus = self._bus
        for i in range(tries):
            if wait_first or i:
                await asyncio.sleep(CONFIRM_DELAY)
            if self._session is None:
                return None
            if self._disconnected():
                continue
            try:
                present = await asyncio.to_thread(self._present_robots)
            except zenoh.ZError as exc:
                _log.debug("members_query_failed", error=str(exc))
                continue
            if not self._token or bus.robot in present:
                return present
            _log.debug("members_query_incomplete", robots=sorted(present))
        _log.warning("members_query_gave_up", tries=tries)
        return None

    def on_alive(self, batch: list[Received]) -> None:
        """Tokens that appeared or vanished, in the order zenoh reported them."""
        bus = self._bus
        if self._session is None:
            return  # handed over after close
        back: float | None = None  # the earliest a teammate that came back had vanished
        now = time.monotonic()
        returned = changed = False
        for key, _, deleted, _ in batch:
            robot = bus.keys.robot_of(key)
            if robot is None:
                continue
            if deleted:
                if self.membership.has(robot):  # a token never seen present changes nothing
                    self._vanished(robot, now)
                continue
            self._leaving.pop(robot, None)
            if self.cut_off:
                self._held.discard(robot)
                returned = True
            gone = self._gone_at.pop(robot, None)
            if gone is not None:
                back = gone if back is None else min(back, gone)
            changed |= not self.membership.has(robot)
            self.membership.update(robot, True)
        if returned and self._confirm is None:
            self._confirm = asyncio.get_running_loop().create_task(self._confirm_members())
        if back is not None and self._session is not None:
            margin = self._lease_s() + 1.0  # a cut link is noticed only after the lease
            n = bus.resend(back - margin)
            _log.info("resent_after_reconnect", messages=n, gone_s=round(now - back, 3))
        if changed:
            bus.members_changed()

    def _lease_s(self) -> float:
        return float(self._bus.config.lease_ms) / 1000

    def _vanished(self, robot: str, now: float) -> None:
        """A member's token vanished: it counts after SETTLE; what this robot sends from now on is
        sent again if it comes back."""
        self._leaving[robot] = None
        bus = self._bus
        if robot != bus.robot:
            self._gone_at.setdefault(robot, now)
            while len(self._gone_at) > 1024:  # forged tokens under made-up names stay bounded
                del self._gone_at[next(iter(self._gone_at))]
            bus.events.vanish(robot)  # even if it comes back within SETTLE
        if self._settle is None:
            self._settle = asyncio.get_running_loop().call_later(SETTLE, self.settled)

    def _link_lost(self) -> None:
        self._bus.events.link_lost()

    def settled(self) -> None:
        """Apply the tokens that vanished: as lost teammates, or held if this client lost its router."""
        self._settle = None
        leaving, self._leaving = list(self._leaving), {}
        if not leaving:
            return
        if self.cut_off or self._disconnected():
            self._held.update(leaving)  # gone from the router's view, or only from ours: asked later
            if not self.cut_off:
                self._set_cut_off(True)
            return
        for robot in leaving:
            self.membership.update(robot, False)
        self._bus.members_changed()

    def _disconnected(self) -> bool:
        """True when this client has no router (zenoh closed the link): its own outage."""
        session = self._session
        if self._bus.config.mode != "client" or session is None:
            return False
        try:
            return not session.info.routers_zid()
        except zenoh.ZError:
            return False

    def _set_cut_off(self, on: bool) -> None:
        self.cut_off = on
        _log.warning("router_lost" if on else "router_back", held=sorted(self._held))
        self._bus.events.cut_off(on)

    async def _confirm_members(self) -> None:
        """Back from an outage: ask who is really alive; drop the held robots that are not."""
        try:  # tokens still present come back meanwhile, so the first query waits too
            present = await self._whole_answer(CONFIRM_TRIES, wait_first=True)
            if present is None:
                return
            for robot in sorted(self._held - present):
                self.membership.update(robot, False)
            self._held.clear()
            self._set_cut_off(False)
            self._bus.members_changed()
        finally:
            self._confirm = None

    def _present_robots(self) -> set[str]:
        """The robots whose tokens a liveliness query finds now (blocking, bounded: in a thread)."""
        bus, session = self._bus, self._session
        assert session is not None
        replies = session.liveliness().get(bus.keys.alive_all(), timeout=1.0)
        out: set[str] = set()
        for r in replies:
            if r.ok is not None:
                robot = bus.keys.robot_of(str(r.ok.key_expr))
                if robot is not None:
                    out.add(robot)
        return out
