"""Cheap runs: bounded awaits without timers, chains of steps run without a nested run."""

from __future__ import annotations

import asyncio
from dataclasses import dataclass, field

import pytest

from bite.interactions import Library
from bite.interactions.base import chain, single_step
from bite.kernel import (
    BehaviorGraph,
    DecideResult,
    Frame,
    GraphRun,
    InteractionContext,
    Observer,
    Step,
)
from bite.kernel.inline import bounded
from bite.kernel.interaction import Interaction

from kernel_helpers import B, Recorder, controls
from memory import MemoryNet


async def test_bounded_returns_at_once_without_arming_a_timer() -> None:
    """A coroutine that never waits finishes in the call, and no timer is left on the loop."""
    loop = asyncio.get_running_loop()
    ran = []

    async def quick() -> None:
        ran.append(1)

    before = len(loop._scheduled)  # type: ignore[attr-defined]
    assert await bounded(quick(), 5.0)
    assert ran == [1] and len(loop._scheduled) == before  # type: ignore[attr-defined]


async def test_bounded_resumes_a_coroutine_that_waits() -> None:
    """A coroutine that suspends gets what it waited for and finishes under the bound."""
    fut: asyncio.Future[int] = asyncio.get_running_loop().create_future()
    got = []

    async def waits() -> None:
        got.append(await fut)
        await asyncio.sleep(0)
        got.append(await asyncio.sleep(0, result=7))

    task = asyncio.create_task(bounded(waits(), 5.0))
    await asyncio.sleep(0)
    fut.set_result(3)
    assert await task is True
    assert got == [3, 7]


async def test_bounded_cuts_off_a_slow_coroutine_and_cancels_it() -> None:
    """Past the bound the coroutine sees CancelledError and bounded says False."""
    seen = []

    async def slow() -> None:
        try:
            await asyncio.Event().wait()
        except asyncio.CancelledError:
            seen.append("cancelled")
            raise

    assert await bounded(slow(), 0.01) is False
    assert seen == ["cancelled"]


async def test_bounded_passes_a_cancellation_and_errors_through() -> None:
    """Cancelling the caller cancels the coroutine; its own errors, TimeoutError too, propagate."""
    seen = []
    started = asyncio.Event()

    async def slow() -> None:
        started.set()
        try:
            await asyncio.Event().wait()
        finally:
            seen.append("finally")

    task = asyncio.create_task(bounded(slow(), 5.0))
    await started.wait()
    task.cancel()
    try:
        await task
    except asyncio.CancelledError:
        seen.append("caller cancelled")
    assert seen == ["finally", "caller cancelled"]

    async def fails() -> None:
        await asyncio.sleep(0)
        raise TimeoutError("its own")

    with pytest.raises(TimeoutError, match="its own"):
        await bounded(fails(), 5.0)


async def test_a_bound_that_falls_due_leaves_the_task_as_it_found_it() -> None:
    """After the bound cut a coroutine off, or fell due as it swallowed the cancellation and
    finished, the task has no cancellation pending and goes on awaiting."""

    async def swallows() -> None:
        try:
            await asyncio.Event().wait()
        except asyncio.CancelledError:
            pass  # and finishes

    async def slow() -> None:
        await asyncio.Event().wait()

    async def caller() -> tuple[bool, bool, int]:
        cut = await bounded(slow(), 0.01)
        swallowed = await bounded(swallows(), 0.01)
        task = asyncio.current_task()
        assert task is not None
        await asyncio.sleep(0)  # a pending cancellation would surface here
        return cut, swallowed, task.cancelling()

    assert await asyncio.create_task(caller()) == (False, True, 0)


async def test_a_bound_that_does_not_fall_due_is_disarmed_and_an_error_after_the_cut_wins() -> None:
    """A coroutine done before the bound leaves no live timer; one that swallows the cut and then
    raises gives its error, and the task keeps no cancellation count."""
    loop = asyncio.get_running_loop()
    fut: asyncio.Future[None] = loop.create_future()
    loop.call_soon(fut.set_result, None)

    async def quick_wait() -> None:
        await fut

    assert await bounded(quick_wait(), 5.0)
    assert all(h.cancelled() for h in loop._scheduled)  # type: ignore[attr-defined]

    async def swallows_then_fails() -> None:
        try:
            await asyncio.Event().wait()
        except asyncio.CancelledError:
            raise ValueError("after the cut") from None

    async def caller() -> int:
        with pytest.raises(ValueError, match="after the cut"):
            await bounded(swallows_then_fails(), 0.01)
        task = asyncio.current_task()
        assert task is not None
        return task.cancelling()

    assert await asyncio.create_task(caller()) == 0


class _Waits(Step):
    """A one-step rule that waits forever (so only the timeout ends it)."""

    async def run(self) -> None:
        await asyncio.Event().wait()


def _first(ctx: InteractionContext) -> DecideResult:
    return DecideResult(ctx.candidates[0])


WAITS = single_step("waits", "decide", _Waits, talks=False, timeout=0.05, fallback=_first, doc="waits")


def _count_nested_runs(monkeypatch) -> list[str]:  # type: ignore[no-untyped-def]
    """The protocols of every interaction run from now on through Algorithm 1's loop (a nested
    run with a stack of its own, not a chain of steps run in place), in order."""
    from bite.kernel import run as run_module

    built: list[str] = []
    real = run_module.InteractionRun._loop

    async def counting(self):  # type: ignore[no-untyped-def]
        built.append(self.interaction.name)
        await real(self)

    monkeypatch.setattr(run_module.InteractionRun, "_loop", counting)
    return built


async def test_a_one_step_protocol_that_waits_is_still_bounded_by_its_timeout() -> None:
    """Run inline, a one-step protocol past its timeout fails over to its fallback, as a nested run did."""
    g = BehaviorGraph([B("s", team=True, next=["x", "y"], points={"decide": "w"}), B("x"), B("y")], "s")
    lib = Library()
    outcomes: list[str] = []

    class Watch(Observer):
        nested = False

        def interaction_ended(self, run: GraphRun, ctx: InteractionContext, seconds: float, outcome: str) -> None:
            outcomes.append(outcome)

    (c,) = controls(g, ["a"], Recorder(), observer=Watch())
    c.resolve = lambda name: WAITS if name == "w" else lib(name)
    await asyncio.wait_for(c.run(), 5)
    assert WAITS.single == "rule"
    assert outcomes == ["fallback: no result in 0.05 s"]


async def test_a_listener_to_nested_stacks_still_sees_the_one_step_run() -> None:
    """An observer of nested stacks gets the one-step protocol's own stack (it then runs nested)."""
    g = BehaviorGraph(
        [B("p", team=True, children=["l", "f"], points={"allocate": "SF2"}), B("l"), B("f")],
        "p",
    )
    stacks: list[tuple[int, tuple[str, ...]]] = []

    class Nested(Observer):
        def stack(self, run: GraphRun, frames: tuple[Frame, ...]) -> None:
            stacks.append((run.depth, tuple(f.name for f in frames)))

    net = MemoryNet(["a", "b"])
    rec = Recorder()
    await asyncio.gather(*(c.run() for c in controls(g, ["a", "b"], rec, net, observer=Nested())))
    assert (1, ("rule",)) in stacks
    assert [rec.ran(r) for r in ("a", "b")] == [["l"], ["f"]]


async def test_s1_picks_its_caller_without_a_nested_run(monkeypatch) -> None:  # type: ignore[no-untyped-def]
    """S1's caller comes from SF2's rule computed on the spot: one interaction run per member, not two."""
    built = _count_nested_runs(monkeypatch)
    g = BehaviorGraph([B("s", team=True, next=["x", "y"], points={"decide": "S1"}), B("x"), B("y")], "s")
    robots = ["a", "b", "c"]
    rec = Recorder()
    await asyncio.gather(*(c.run() for c in controls(g, robots, rec, MemoryNet(robots))))
    assert built == ["S1", "S1", "S1"]
    assert {tuple(rec.ran(r)) for r in robots} == {("s", "x")}


async def test_a_behavior_that_returns_at_once_runs_without_a_task_of_its_own() -> None:
    """An atomic behavior that never waits runs in the kernel's task; one that waits gets its own."""
    import contextvars

    mark: contextvars.ContextVar[str] = contextvars.ContextVar("mark", default="")
    tasks: dict[str, asyncio.Task[object] | None] = {}

    async def waits(frame: Frame, rec: Recorder) -> None:
        await asyncio.sleep(0)
        tasks["waits-after"] = asyncio.current_task()

    class Marks(Recorder):
        def atomic(self, robot: str):  # type: ignore[no-untyped-def]
            inner = super().atomic(robot)

            class _A(inner):  # type: ignore[valid-type, misc]
                async def run(self) -> None:
                    tasks[self.frame.name] = asyncio.current_task()
                    mark.set(self.frame.name)  # in the behavior's own context, never the kernel's
                    await super().run()

            return _A

    g = BehaviorGraph([B("quick", next=["waits"]), B("waits")], "quick")
    rec = Marks({"waits": waits})
    (c,) = controls(g, ["a"], rec)
    async with asyncio.timeout(5):
        await c.run()  # in this task (wait_for would make another)
    me = asyncio.current_task()
    assert rec.ran("a") == ["quick", "waits"]
    assert tasks["quick"] is me and tasks["waits"] is me  # both start where they stand
    assert tasks["waits-after"] is not me  # the one that waited went on in its own task
    assert mark.get() == ""  # what a behavior set in its context did not leak into the kernel's
    assert [e for _, e, b in rec.events if b == "waits"] == ["run", "stop"]


class _Mark(Step):
    """The first step of a two-step chain: notes it ran."""

    async def run(self) -> None:
        self.ctx.state.ran.append("first")


class _Hang(Step):
    """The second step: waits until cancelled, and says it was stopped."""

    async def run(self) -> None:
        await asyncio.Event().wait()

    async def stop(self) -> None:
        self.ctx.state.ran.append("stopped")


@dataclass
class _Ran:
    ran: list[str] = field(default_factory=list)


HANGS = Interaction(
    "hangs",
    "decide",
    BehaviorGraph(chain("first", "second"), "first"),
    {"first": _Mark, "second": _Hang},
    _Ran,
    timeout=0.05,
    fallback=_first,
)


def test_chains_of_steps_are_recognised_and_others_are_not() -> None:
    """SF8 (cast, tally) and one-step rules are chains; a protocol with an inner point is not."""
    lib = Library()
    assert lib("SF8").chain == ("cast", "tally") and lib("SF1").chain == ("rule",)
    assert lib("S1").chain == () and lib("SF9").chain == ()
    assert HANGS.chain == ("first", "second")


async def test_a_chain_run_in_place_commits_what_the_nested_run_commits(monkeypatch) -> None:  # type: ignore[no-untyped-def]
    """SF8 among three robots gives the same winners whether it runs in place or nested (an
    observer of nested stacks forces the nested run), and in place runs no nested loop."""
    built = _count_nested_runs(monkeypatch)
    g = BehaviorGraph([B("s", team=True, next=["x", "y"], points={"decide": "SF8"}), B("x"), B("y")], "s")
    robots = ["a", "b", "c"]

    class Nested(Observer):
        def stack(self, run: GraphRun, frames: tuple[Frame, ...]) -> None:
            pass

    ran = {}
    for name, observer in (("in place", None), ("nested", Nested())):
        rec = Recorder()
        await asyncio.wait_for(
            asyncio.gather(*(c.run() for c in controls(g, robots, rec, MemoryNet(robots), observer=observer))), 5
        )
        ran[name] = {r: tuple(rec.ran(r)) for r in robots}
        ran[name + " runs"] = built[:]
        built.clear()
    assert ran["in place"] == ran["nested"] == dict.fromkeys(robots, ("s", "x"))
    assert ran["in place runs"] == [] and ran["nested runs"] == ["SF8"] * 3


async def test_a_timeout_in_a_chains_second_step_stops_it_and_the_fallback_runs() -> None:
    """Run in place, a chain's timeout cancels the step under way, stops it, and fails over."""
    g = BehaviorGraph([B("s", team=True, next=["x", "y"], points={"decide": "h"}), B("x"), B("y")], "s")
    lib = Library()
    states: list[_Ran] = []
    outcomes: list[str] = []

    class Watch(Observer):
        nested = False

        def interaction_ended(self, run: GraphRun, ctx: InteractionContext, seconds: float, outcome: str) -> None:
            outcomes.append(outcome)
            states.append(ctx.state)

    rec = Recorder()
    (c,) = controls(g, ["a"], rec, observer=Watch())
    c.resolve = lambda name: HANGS if name == "h" else lib(name)
    await asyncio.wait_for(c.run(), 5)
    assert outcomes == ["fallback: no result in 0.05 s"]
    assert states[0].ran == ["first", "stopped"]
    assert rec.ran("a") == ["s", "x"]
