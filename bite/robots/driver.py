"""The robot driver interface: what taskwork may ask of a robot, whatever the robot is.

Units: millimetres, radians, seconds of the robot's clock (a simulation may run faster than real
time; ``clock`` follows it). A driver that loses its robot raises
:class:`~bite.errors.RobotUnavailable` from :meth:`Driver.next_reading`.

A driver is an async context manager: ``async with driver:`` connects (bounded by the driver's
own timeout) and, on the way out, stops the robot and releases it. :class:`DriverBase` gives a
driver that form from its ``start`` and ``close``. ``capabilities`` says what the robot has
(:data:`bite.robots.CAPABILITIES`), so taskwork can adapt: a base without a head searches by
turning its body.
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Protocol, Self

__all__ = ["Clock", "Driver", "DriverBase", "Reading", "Sighting", "WallClock"]


@dataclass(frozen=True, slots=True)
class Sighting:
    """A teammate perceived: distance (mm) and bearing (rad, relative to the body's heading)."""

    robot: str
    distance: float
    bearing: float


@dataclass(frozen=True, slots=True)
class Reading:
    """One sensor update: odometry pose, head angles, teammates seen, other sensor values."""

    t: float
    x: float
    y: float
    heading: float
    head_pan: float = 0.0
    head_tilt: float = 0.0
    seen: tuple[Sighting, ...] = ()
    sensors: Mapping[str, float] = field(default_factory=dict)


class Clock(Protocol):
    """The robot's time."""

    def now(self) -> float:
        """Seconds since an arbitrary start."""

    async def sleep(self, seconds: float) -> None:
        """Wait ``seconds`` of this clock."""


class WallClock:
    """Real time."""

    def now(self) -> float:
        return time.monotonic()

    async def sleep(self, seconds: float) -> None:
        await asyncio.sleep(seconds)


class Driver(Protocol):
    """One robot."""

    robot: str
    capabilities: frozenset[str]

    async def __aenter__(self) -> Self:
        """Connect: :meth:`start`."""

    async def __aexit__(self, *exc: object) -> None:
        """Stop the robot and release it: :meth:`stop`, then :meth:`close`."""

    @property
    def clock(self) -> Clock:
        """The robot's clock."""

    async def start(self) -> None:
        """Connect (bounded by the driver's own timeout)."""

    async def close(self) -> None:
        """Stop the robot and release it."""

    def walk(self, forward: float, strafe: float, turn: float) -> None:
        """Body velocities: mm/s forward, mm/s to the left, rad/s counter-clockwise (clamped)."""

    def head(self, pan: float, tilt: float = 0.0) -> None:
        """Head angles in radians (clamped to the robot's range)."""

    def stop(self) -> None:
        """Zero every velocity now."""

    @property
    def latest(self) -> Reading:
        """The most recent reading."""

    async def next_reading(self) -> Reading:
        """Wait for the next reading."""

    def figures(self, wall_s: float) -> Mapping[str, float]:
        """The driver's own figures for the run's summary (rates over ``wall_s`` seconds)."""


class DriverBase:
    """The async-context-manager form of a driver, from its ``start``, ``stop`` and ``close``."""

    async def start(self) -> None:
        """Connect (nothing to do by default)."""

    def stop(self) -> None:
        """Zero every velocity now (nothing to do by default)."""

    async def close(self) -> None:
        """Release the robot (nothing to do by default)."""

    async def __aenter__(self) -> Self:
        await self.start()
        return self

    async def __aexit__(self, *exc: object) -> None:
        self.stop()
        await self.close()
