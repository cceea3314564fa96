"""Taskwork: the code of atomic behaviors, written by users against a small lifecycle.

A taskwork class derives :class:`Taskwork` and overrides the hooks it needs, each with one job:

- ``__init__(ctx)``: configuration only (read ``ctx.params``); no I/O.
- ``async setup()``: get ready (bounded by ``SETUP_TIMEOUT``).
- ``step(reading) -> bool``: called on every sensor reading; act through ``ctx.robot`` and return
  True when the behavior is done. Never block here. A plain ``def``, never ``async def``.
- or override ``async run()`` for a behavior that is easier to write as a coroutine.
- ``async stop()``: the behavior was pre-empted or finished; the default stops the robot.

``setup``, ``run`` and ``stop`` are coroutines (``async def``), ``step`` is not: the kind of each
hook a class overrides is checked when the class is imported (by ``bite check`` and before a run
starts, :func:`hook_problems`), naming the file and line of the hook written the wrong way.

A behavior also ends when its ``until`` condition holds; the kernel then cancels ``run`` and calls
``stop``. An exception from any hook (or from ``__init__``, or a taskwork name that does not
import) ends the robot's mission with a :class:`~bite.errors.TaskworkError` naming the behavior,
the class, the hook, and the file and line where it was raised.
"""

from __future__ import annotations

import asyncio
import importlib
import inspect
from collections.abc import Callable, Mapping
from dataclasses import dataclass

import structlog

from .kernel import Frame, TaskworkError, Value
from .robots import Clock, Driver, Reading

__all__ = ["SETUP_TIMEOUT", "TaskContext", "Taskwork", "TaskworkFactory", "hook_problems"]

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


_COROUTINES = ("setup", "run", "stop")


def _where(fn: object) -> str:
    fn = inspect.unwrap(fn)  # type: ignore[arg-type]
    code = getattr(fn, "__code__", None)
    file = inspect.getsourcefile(fn) if code is not None else None  # type: ignore[arg-type]
    return f"{file}:{code.co_firstlineno}" if file and code is not None else "(unknown file)"


def hook_problems(cls: type[Taskwork]) -> list[str]:
    """What is wrong with the kind of each hook ``cls`` overrides: ``setup``, ``run`` and ``stop``
    written as a plain ``def``, or ``step`` as ``async def`` (it would never run: its coroutine is
    never awaited, and the behavior would count as done at once), each with the file and line."""
    problems = []
    for name in (*_COROUTINES, "step"):
        fn = getattr(cls, name, None)
        if fn is None or fn is getattr(Taskwork, name):
            continue
        coroutine = inspect.iscoroutinefunction(inspect.unwrap(fn))
        if name == "step" and (coroutine or inspect.isasyncgenfunction(fn)):
            problems.append(
                f"{_where(fn)}: {cls.__qualname__}.step is async def, but the kernel calls step on every"
                " reading and takes its return value at once: write def step(self, reading) -> bool, or"
                " put a loop that awaits in async def run(self)"
            )
        elif name != "step" and not coroutine:
            problems.append(
                f"{_where(fn)}: {cls.__qualname__}.{name} is a plain def, but the kernel awaits it: write"
                f" async def {name}(self)"
            )
    return problems


class TaskworkRunner:
    """Adapts a Taskwork to the kernel's Atomic: setup (bounded), run, stop.

    The kernel runs ``setup`` first and judges the behavior's termination condition only after it.
    Whatever a hook raises becomes a :class:`TaskworkError` naming the behavior and the class.
    """

    def __init__(self, work: Taskwork, behavior: str, name: str) -> None:
        self.work = work
        self.behavior = behavior
        self.name = name

    def _failed(self, hook: str, exc: Exception) -> TaskworkError:
        return TaskworkError(self.behavior, exc, f"{hook}() of {self.name}")

    async def setup(self) -> None:
        try:
            async with asyncio.timeout(SETUP_TIMEOUT):
                await self.work.setup()
        except TimeoutError as exc:
            raise self._failed("setup", exc) from exc
        except Exception as exc:
            raise self._failed("setup", exc) from exc

    async def run(self) -> None:
        try:
            await self.work.run()
        except Exception as exc:
            raise self._failed("run", exc) from exc

    async def stop(self) -> None:
        try:
            await self.work.stop()
        except Exception as exc:
            raise self._failed("stop", exc) from exc


@dataclass
class TaskworkFactory:
    """Builds the atomic behavior of a frame: the spec's taskwork class (``module:Class``), or Idle.

    ``context(frame)`` makes the :class:`TaskContext` of one activation. Classes are imported once;
    a name that does not import, or an ``__init__`` that raises, is a :class:`TaskworkError`.
    """

    context: Callable[[Frame], TaskContext]

    def __post_init__(self) -> None:
        self._classes: dict[str, type[Taskwork]] = {}

    def resolve(self, name: str, behavior: str) -> type[Taskwork]:
        """The class named ``module:Class``."""
        cls = self._classes.get(name)
        if cls is None:
            module, _, attr = name.partition(":")
            try:
                found = getattr(importlib.import_module(module), attr)
            except Exception as exc:
                raise TaskworkError(behavior, exc, f"import of {name}") from exc
            if not (isinstance(found, type) and issubclass(found, Taskwork)):
                raise TaskworkError(behavior, TypeError(f"{name} is not a Taskwork class"), f"import of {name}")
            wrong = hook_problems(found)
            if wrong:
                raise TaskworkError(behavior, TypeError("; ".join(wrong)), f"import of {name}")
            cls = self._classes[name] = found
        return cls

    def __call__(self, frame: Frame) -> TaskworkRunner:
        name = frame.behavior.taskwork
        cls = Idle if name is None else self.resolve(name, frame.name)
        label = name or "Idle"
        try:
            work = cls(self.context(frame))
        except Exception as exc:
            raise TaskworkError(frame.name, exc, f"__init__ of {label}") from exc
        return TaskworkRunner(work, frame.name, label)


class Idle(Taskwork):
    """An atomic behavior with no taskwork: keeps the robot still until its condition ends it."""

    def step(self, reading: Reading) -> bool:
        return False
