"""Team membership from liveliness tokens: who is alive now, and who joined or left.

A killed agent's token disappears within milliseconds (its TCP link closes); a frozen or cut-off
one only after the lease (``BusConfig.lease_ms``, 2 s by default).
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

    def subscribe(self, listener: Listener) -> None:
        """Call ``listener(robot, joined)`` on every change."""
        self._listeners.append(listener)

    def update(self, robot: str, present: bool) -> None:
        """Record that ``robot``'s token appeared (True) or vanished (False)."""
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
