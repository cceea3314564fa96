"""Team membership from liveliness tokens: who is alive now, and who joined or left.

A killed agent's token disappears within milliseconds (its TCP link closes); a frozen or cut-off
one only after the lease (``BusConfig.lease_ms``, 2 s by default).

Membership is one view per mission epoch: a robot the team dropped (:meth:`Membership.exclude`)
is never alive again for this mission, even when its token comes back (a robot resumed after a
stop past the lease holds its token again for a moment before it learns it was dropped and
stops). Listeners still hear its token come and go (the team watch then tells it it was
dropped), and every message it sends is dropped by the bus.
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable, Iterable

__all__ = ["Membership"]

Listener = Callable[[str, bool], None]


class Membership:
    """The set of robots whose liveliness token is present."""

    def __init__(self) -> None:
        self._alive: set[str] = set()
        self._out: set[str] = set()  # dropped for the rest of the mission
        self._out_present: set[str] = set()  # of those, whose token is back
        self._listeners: list[Listener] = []
        self._changed = asyncio.Event()

    def alive(self) -> frozenset[str]:
        """Robots alive now."""
        return frozenset(self._alive)

    def within(self, robots: frozenset[str]) -> bool:
        """True when every robot alive now is one of ``robots`` (no copy of the set)."""
        return self._alive <= robots

    def has(self, robot: str) -> bool:
        """True when ``robot``'s token is present."""
        return robot in self._alive

    def excluded(self) -> frozenset[str]:
        """Robots dropped for the rest of the mission (never alive again)."""
        return frozenset(self._out)

    def any_out(self) -> bool:
        """True when some robot was dropped for the rest of the mission."""
        return bool(self._out)

    def is_out(self, robot: str) -> bool:
        """True when ``robot`` was dropped for the rest of the mission."""
        return robot in self._out

    def exclude(self, robot: str) -> None:
        """Drop ``robot`` for the rest of the mission: it leaves now (if alive) and never rejoins."""
        if robot in self._out:
            return
        self._out.add(robot)
        if robot in self._alive:
            self._out_present.add(robot)
            self._alive.discard(robot)
            self._changed.set()
            for listener in list(self._listeners):
                listener(robot, False)

    def subscribe(self, listener: Listener) -> None:
        """Call ``listener(robot, joined)`` on every change."""
        self._listeners.append(listener)

    def update(self, robot: str, present: bool) -> None:
        """Record that ``robot``'s token appeared (True) or vanished (False); a robot excluded stays
        out of :meth:`alive`, its listeners told all the same."""
        if robot in self._out:
            if present == (robot in self._out_present):
                return
            (self._out_present.add if present else self._out_present.discard)(robot)
            for listener in list(self._listeners):
                listener(robot, present)
            return
        if present == (robot in self._alive):
            return
        (self._alive.add if present else self._alive.discard)(robot)
        self._changed.set()
        for listener in list(self._listeners):
            listener(robot, present)

    async def wait_for(self, robots: Iterable[str], within: float) -> frozenset[str]:
        """Wait up to ``within`` seconds until all ``robots`` are alive; return those still missing."""
        want = frozenset(robots)
        try:
            async with asyncio.timeout(within):
                while not want <= self._alive:
                    self._changed.clear()
                    await self._changed.wait()
        except TimeoutError:
            pass
        return want - self._alive
