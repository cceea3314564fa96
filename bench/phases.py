"""Where a slot's time goes on an agent's event-loop thread (``python -m bench.separate --phases``).

Each phase is a set of bite functions, wrapped for the run so that each call adds the loop
thread's CPU time it took (``time.thread_time``) to its phase, less the time of any phase called
inside it (a decision record's put counts as ``put``, not as ``telemetry``). Whatever the slot
spent outside every phase is ``rest``: for a protocol, the kernel and the interaction's steps.

Besides the phases, the Python calls made on the loop thread during one slot of each pattern are
counted (``sys.setprofile``, in the last warm-up iteration, which the figures leave out; every
resumption of a coroutine counts as a call, and so do the wrappers): a slot's CPU divided by its
calls is about what one call costs where a decision runs, after the loop slept and other
processes ran on the core.

The wrappers cost something themselves (two reads of the thread's CPU clock per call, a system
call each), so the slots are slower with ``--phases`` than without: the split is for reading
where the time goes, the headline figures come from runs without it.

Only the benchmark wraps anything; bite itself is unchanged by it.
"""

from __future__ import annotations

import functools
import inspect
import sys
import time
from collections import defaultdict
from collections.abc import Callable
from typing import Any

from bite.agent.telemetry import Telemetry
from bite.bus.bridge import Relay
from bite.bus.bus import Bus
from bite.bus.channel import BusChannel
from bite.bus.publishers import Publishers
from bite.kernel import control

__all__ = ["PHASES", "Phases"]

# phase -> the functions it is made of (a class's or a module's; plain functions only: a coroutine
# function's wrapper would time the making of the coroutine, not its run)
PHASES: dict[str, tuple[tuple[Any, str], ...]] = {
    "put": ((Publishers, "put"),),  # zenoh's put (or the skip of an unheard one), from the loop
    "receive": ((Relay, "_flush"),),  # what zenoh's thread handed over: parse, decode, deliver
    "channel": ((Bus, "open"), (BusChannel, "expect"), (BusChannel, "close")),
    "encode": ((Bus, "publish"),),  # the codec, the resend log, the counters (put apart)
    "telemetry": ((Telemetry, "stack"), (Telemetry, "interaction_started"), (Telemetry, "interaction_ended")),
    # start and stop of atomic behaviors: Leaves.begin, and the kernel running a behavior's code
    # (its run, its stop) where it stands until it first waits
    "behaviors": ((control.Leaves, "begin"), (control, "drive")),
}


class Phases:
    """Phase times per pattern, in seconds, summed over the slots that count."""

    def __init__(self) -> None:
        self.pattern: str | None = None  # the slot under way, None outside counted slots
        self.spent: dict[str, dict[str, float]] = defaultdict(lambda: defaultdict(float))
        self.slots: dict[str, int] = defaultdict(int)
        self.calls: dict[str, int] = {}
        self._inner: list[float] = []  # per open phase call: the time of phases inside it
        self._undo: list[tuple[Any, str, Any]] = []

    def install(self) -> None:
        """Wrap every phase's functions (for the rest of the process)."""
        for phase, where in PHASES.items():
            for owner, name in where:
                real = vars(owner)[name]
                if inspect.iscoroutinefunction(real):
                    raise TypeError(f"{name} is a coroutine function: its wrapper would time nothing")
                self._undo.append((owner, name, real))
                setattr(owner, name, self._timed(phase, real))

    def uninstall(self) -> None:
        for cls, name, real in reversed(self._undo):
            setattr(cls, name, real)
        self._undo.clear()

    def _timed(self, phase: str, real: Callable[..., Any]) -> Callable[..., Any]:
        inner = self._inner

        @functools.wraps(real)
        def timed(*args: Any, **kwargs: Any) -> Any:
            if self.pattern is None:
                return real(*args, **kwargs)
            t = time.thread_time()
            inner.append(0.0)
            try:
                return real(*args, **kwargs)
            finally:
                took = time.thread_time() - t
                own = took - inner.pop()
                if inner:
                    inner[-1] += took
                self.spent[self.pattern][phase] += own

        return timed

    async def slot(self, pattern: str, counted: bool, run: Callable[[], Any]) -> Any:
        """Run one slot (``run()``, awaited), timing its phases if it ``counted``."""
        if not counted:
            return await run()
        self.pattern = pattern
        t = time.thread_time()
        try:
            return await run()
        finally:
            self.spent[pattern]["slot"] += time.thread_time() - t
            self.slots[pattern] += 1
            self.pattern = None

    async def count_calls(self, pattern: str, run: Callable[[], Any]) -> Any:
        """Run one slot, counting the Python calls the loop thread makes during it (none while a
        profiler holds the thread's hook: ``BENCH_PROFILE``, which this would switch off)."""
        if sys.getprofile() is not None:
            return await run()
        n = 0

        def profile(frame: Any, event: str, arg: Any) -> None:
            nonlocal n
            if event == "call":
                n += 1

        sys.setprofile(profile)  # this thread only
        try:
            return await run()
        finally:
            sys.setprofile(None)
            self.calls[pattern] = n

    def report(self) -> dict[str, dict[str, float]]:
        """Per pattern: µs per slot of each phase, of the slot, of the rest, and the calls counted."""
        out: dict[str, dict[str, float]] = {}
        for pattern, spent in self.spent.items():
            n = self.slots[pattern]
            row = {phase: round(spent.get(phase, 0.0) / n * 1e6, 1) for phase in PHASES}
            row["slot"] = round(spent["slot"] / n * 1e6, 1)
            row["rest"] = round(row["slot"] - sum(row[p] for p in PHASES), 1)
            row["calls"] = self.calls.get(pattern, 0)
            out[pattern] = row
        return out
