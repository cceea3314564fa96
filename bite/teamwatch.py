"""Watching the teammates: who finished, who vanished, and what the spec says to do about it.

A teammate that vanishes without saying it is done is noticed by liveliness at once when its
process dies, or after the lease (``BusConfig.lease_ms``, 2 s by default) when it freezes or is
cut off. After a grace of ``LOSS_GRACE`` (its final "done" state may still be on the way) the
mission aborts with :class:`~bite.errors.PeerLostError`, or goes on with a warning when the spec
says ``on_member_lost: continue``.
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable, Sequence

import structlog

from .bus import Bus, RobotState
from .errors import PeerLostError

__all__ = ["LOSS_GRACE", "TeamWatch"]

LOSS_GRACE = 0.5
FINAL = ("done", "failed", "stopped")

_log = structlog.get_logger("bite.agent")


class TeamWatch:
    """Turns a teammate's disappearance into an abort (or a warning), after a short grace."""

    def __init__(
        self,
        robot: str,
        team: Sequence[str],
        bus: Bus,
        *,
        policy: str = "abort",
        where: Callable[[], str] = lambda: "-",
    ) -> None:
        self.robot = robot
        self.team = team
        self.bus = bus
        self.policy = policy
        self.where = where
        self.finished: dict[str, str] = {}  # robot -> "done" or "failed: why"
        self._lost: asyncio.Queue[str] = asyncio.Queue(maxsize=64)

    def on_state(self, state: RobotState) -> None:
        """Note a teammate's final state."""
        if state.sender != self.robot and state.status in FINAL:
            self.finished[state.sender] = state.status if not state.error else f"{state.status}: {state.error}"

    def on_member(self, robot: str, joined: bool) -> None:
        """Liveliness changed (a bus membership listener)."""
        if not joined and robot in self.team and robot != self.robot:
            try:
                self._lost.put_nowait(robot)
            except asyncio.QueueFull:
                pass  # 64 losses pending: the mission is ending anyway

    async def run(self) -> None:
        """Until cancelled: raise :class:`PeerLostError` for a teammate lost before it was done."""
        while True:
            robot = await self._lost.get()
            await asyncio.sleep(LOSS_GRACE)
            ended = self.finished.get(robot)
            if ended == "done" or robot in self.bus.alive():
                continue
            why = f"robot {robot!r} left ({ended})" if ended else f"robot {robot!r} was lost (liveliness)"
            if self.policy == "continue":
                _log.warning("member_lost", lost=robot, stack=self.where())
                continue
            raise PeerLostError(f"{why} while running {self.where()}")
