"""What a run of a behavior graph talks through: its inbox, its collaborators, its hooks.

- :class:`Truths` and :class:`Inbox`: the world model posts condition truths into the kernel's
  inbox; only the newest truths matter, so the inbox holds one truths slot plus at most one
  wake-up, and posting never waits (the world model can never block on the kernel).
- :class:`ConditionLink`: the kernel's side of the world-model queues.
- :class:`Atomic`: the code of an atomic behavior (taskwork, or an interaction step).
- :class:`Observer`: hooks for monitors and metrics.
- :class:`Collaborators`: the collaborators every run shares with the runs nested in it (the protocol
  resolver, the channel factory, the observer, the robots' attributes, who is alive, the facts),
  so an interaction's run is created from its parent's in one call.
"""

from __future__ import annotations

import asyncio
import contextvars
import functools
from collections import deque
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Protocol

from .conditions import Value
from .interaction import ChannelFactory, Interaction, InteractionContext

if TYPE_CHECKING:
    from .run import GraphRun
    from .stack import Frame

__all__ = ["DECISION", "Atomic", "Collaborators", "ConditionLink", "Inbox", "Observer", "Resolver", "Truths"]

DECISION: contextvars.ContextVar[str] = contextvars.ContextVar("bite_decision", default="")
"""The decision instance the current task works for ("" outside interactions); logs bind it."""

Resolver = Callable[[str], Interaction]


@dataclass(frozen=True, slots=True)
class Truths:
    """Which watched conditions hold, as of the kernel's stack ``version``.

    ``holds`` contains ``("until", name)`` for termination conditions and ``("when", name)`` for
    preconditions that are true.
    """

    version: int
    holds: frozenset[tuple[str, str]]
    interrupts: frozenset[tuple[str, int]] = frozenset()  # (behavior, rule) whose interrupt holds


@dataclass(frozen=True, slots=True)
class Ready:
    """The atomic behavior of frame ``frame_id`` finished its setup."""

    frame_id: int


@dataclass(frozen=True, slots=True)
class Finished:
    """The atomic behavior of frame ``frame_id`` returned (``error`` None) or raised."""

    frame_id: int
    error: BaseException | None


@dataclass(frozen=True, slots=True)
class Lost:
    """Teammate ``robot`` is gone: re-run the nearest allocation it took part in."""

    robot: str


class Wake:
    """Fresh truths wait in the inbox's truths slot."""


WAKE = Wake()


class Inbox:
    """The kernel's inbox: the newest truths, at most one wake-up, and behaviors' events.

    Created before the kernel and the world model, so neither is patched onto the other. One
    reader (the kernel's loop) takes events in order; it holds at most ``size`` events besides
    the one wake-up, which always fits, so posting truths never waits and never fails. Events
    sit in a deque and the waiting reader on one future: an ``asyncio.Queue`` would cost several
    calls per event for waiters a single reader never has.
    """

    def __init__(self, size: int = 256) -> None:
        self.posted = Truths(-1, frozenset())
        self._size = size
        self._events: deque[Wake | Ready | Finished | Lost] = deque()
        self._reader: asyncio.Future[None] | None = None  # the loop waiting in get
        self._writers: deque[asyncio.Future[None]] = deque()  # behaviors waiting for room
        self._wake_queued = False
        self.on_interrupt: Callable[[Truths], None] | None = None  # told at once, not queued (the kernel)

    def empty(self) -> bool:
        """Whether no event waits to be read."""
        return not self._events

    def _wake_reader(self) -> None:
        reader = self._reader
        if reader is not None and not reader.done():
            reader.set_result(None)

    async def post(self, truths: Truths) -> None:
        """Deliver fresh condition truths; never waits (the newer replaces any not yet read).
        Truths in which an interrupt holds are also told to ``on_interrupt`` at once: the kernel
        may be busy in an interaction, not reading its inbox."""
        if truths.interrupts and self.on_interrupt is not None:
            self.on_interrupt(truths)
        if truths.version >= self.posted.version:
            self.posted = truths
        if not self._wake_queued:
            self._wake_queued = True
            self._events.append(WAKE)
            self._wake_reader()

    def put_nowait(self, event: Ready | Finished | Lost) -> bool:
        """Queue ``event`` for the loop; False (nothing queued) if the inbox is full."""
        if len(self._events) - self._wake_queued >= self._size:
            return False
        self._events.append(event)
        self._wake_reader()
        return True

    async def put(self, event: Ready | Finished | Lost) -> None:
        """Queue ``event``, waiting while the inbox is full."""
        while not self.put_nowait(event):
            room = asyncio.get_running_loop().create_future()
            self._writers.append(room)
            try:
                await room
            finally:
                if room in self._writers:  # cancelled while waiting
                    self._writers.remove(room)

    async def get(self) -> Wake | Ready | Finished | Lost:
        """The next event; a :class:`Wake` means ``posted`` may be newer."""
        events = self._events
        while not events:
            reader = self._reader = asyncio.get_running_loop().create_future()
            try:
                await reader
            finally:
                self._reader = None
        event = events.popleft()
        if event is WAKE:
            self._wake_queued = False
        else:
            while self._writers:  # one event out: room for one waiting behavior
                room = self._writers.popleft()
                if not room.done():
                    room.set_result(None)
                    break
        return event


class Atomic(Protocol):
    """The code of an atomic behavior: taskwork, or an interaction step.

    An atomic behavior may also have ``async setup()``; the kernel runs it first and judges the
    behavior's termination condition only after it.
    """

    async def run(self) -> None:
        """Act until done; returning terminates the behavior."""

    async def stop(self) -> None:
        """Clean up after being pre-empted (called after cancellation)."""


class ConditionLink(Protocol):
    """The kernel's side of the world-model queues."""

    async def stack_changed(self, frames: tuple[Frame, ...], version: int, deciding: Frame | None) -> None:
        """Tell the world model the stack (and which behavior's successors are being chosen)."""


class Observer:
    """Hooks for monitors and metrics; every method is a no-op by default.

    ``run.depth`` is 0 for the task's own graph and grows by one per nested interaction. An
    observer that looks at the task's own run only sets ``nested = False``: the runs nested in
    interactions then skip its hooks (and the snapshots they would pass), and a run calls only
    the hooks a subclass overrides.
    """

    nested: bool = True

    def stack(self, run: GraphRun, frames: tuple[Frame, ...]) -> None:
        """The stack changed."""

    def interaction_started(self, run: GraphRun, ctx: InteractionContext) -> None:
        """An interaction instance opened."""

    def interaction_ended(self, run: GraphRun, ctx: InteractionContext, seconds: float, outcome: str) -> None:
        """An interaction instance closed: ``outcome`` is "ok", "fallback: <reason>" or "failed: <reason>"."""


@dataclass(frozen=True)
class Collaborators:
    """The collaborators a run shares with every interaction run nested in it."""

    resolve: Resolver
    channels: ChannelFactory | None = None
    observer: Observer = field(default_factory=Observer)
    attributes: Mapping[str, Mapping[str, Value]] = field(default_factory=dict)
    alive: Callable[[], frozenset[str]] | None = None
    facts: Mapping[str, Value] = field(default_factory=dict)

    @functools.cached_property
    def listens(self) -> Listens:
        """Which of the observer's hooks anyone listens to (worked out once, not per run)."""
        obs = type(self.observer)
        stack = obs.stack is not Observer.stack
        ends = obs.interaction_started is not Observer.interaction_started or (
            obs.interaction_ended is not Observer.interaction_ended
        )
        nested = self.observer.nested
        return Listens(stack, nested and stack, ends, nested and ends)


@dataclass(frozen=True, slots=True)
class Listens:
    """Which observer hooks a run calls: at the task's depth, and in the runs nested in it."""

    stack: bool
    nested_stack: bool
    interactions: bool
    nested_interactions: bool
