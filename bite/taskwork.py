"""Taskwork: the code of atomic behaviors, written by users against a small lifecycle.

A taskwork class derives :class:`Taskwork` and overrides the hooks it needs, each with one job:

- ``__init__(ctx)``: configuration only (read ``ctx.params``); no I/O.
- ``async setup()``: get ready (bounded by ``SETUP_TIMEOUT``).
- ``step(reading) -> bool``: called on every sensor reading; act through ``ctx.robot`` and return
  True when the behavior is done. Never block here.
- or override ``async run()`` for a behavior that is easier to write as a coroutine.
- ``async stop()``: the behavior was pre-empted or finished; the default stops the robot.

A behavior also ends when its ``until`` condition holds; the kernel then cancels ``run`` and calls
``stop``. An exception from a hook ends the robot's mission with a ``TaskworkError``.
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable, Mapping
from dataclasses import dataclass

import structlog

from .kernel import Value
from .robots import Clock, Driver, Reading

__all__ = ["SETUP_TIMEOUT", "TaskContext", "Taskwork"]

SETUP_TIMEOUT = 10.0


@dataclass
class TaskContext:
    """What a taskwork instance may use."""

    me: str
    behavior: str
    robot: Driver
    params: Mapping[str, Value]
    facts: Mapping[str, Value]
    set_facts: Callable[[Mapping[str, Value]], None]
    who: Callable[[str], frozenset[str]]
    attributes: Mapping[str, Mapping[str, Value]]

    @property
    def clock(self) -> Clock:
        """The robot's clock (simulated time when the world runs faster)."""
        return self.robot.clock

    def set_fact(self, name: str, value: Value) -> None:
        """Tell the world model a fact's new value."""
        self.set_facts({name: value})

    @property
    def log(self) -> structlog.typing.FilteringBoundLogger:
        """A logger bound to this behavior."""
        log: structlog.typing.FilteringBoundLogger = structlog.get_logger("bite.taskwork")
        return log.bind(behavior=self.behavior)


class Taskwork:
    """Base class of atomic behaviors' code."""

    def __init__(self, ctx: TaskContext) -> None:
        self.ctx = ctx

    async def setup(self) -> None:
        """Get ready before the first step."""

    def step(self, reading: Reading) -> bool:
        """React to one reading; return True when done. The default never finishes."""
        return False

    async def run(self) -> None:
        """Call :meth:`step` on every reading until it returns True."""
        robot = self.ctx.robot
        if self.step(robot.latest):
            return
        while True:
            reading = await robot.next_reading()
            if self.step(reading):
                return

    async def stop(self) -> None:
        """Stop the robot."""
        self.ctx.robot.stop()


class TaskworkRunner:
    """Adapts a Taskwork to the kernel's Atomic: setup (bounded), run, stop.

    The kernel runs ``setup`` first and judges the behavior's termination condition only after it.
    """

    def __init__(self, work: Taskwork) -> None:
        self.work = work

    async def setup(self) -> None:
        async with asyncio.timeout(SETUP_TIMEOUT):
            await self.work.setup()

    async def run(self) -> None:
        await self.work.run()

    async def stop(self) -> None:
        await self.work.stop()


class Idle(Taskwork):
    """An atomic behavior with no taskwork: keeps the robot still until its condition ends it."""

    def step(self, reading: Reading) -> bool:
        return False
