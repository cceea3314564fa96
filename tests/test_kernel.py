"""Algorithm 1 on small graphs: choice, allocation, termination, cycles, chain ends."""

from __future__ import annotations

import asyncio

import pytest

from bite.kernel import BehaviorGraph, Frame, TaskworkError

from kernel_helpers import B, Facts, Recorder, controls, forever, settle


async def run_all(*cs: object, within: float = 5.0) -> None:
    async with asyncio.timeout(within):
        await asyncio.gather(*(c.run() for c in cs))  # type: ignore[attr-defined]


async def test_chain_runs_in_order_and_ends() -> None:
    """A chain s -> t -> u runs in order and the stack empties at its end."""
    g = BehaviorGraph([B("s", next=["t"]), B("t", next=["u"]), B("u")], "s")
    rec = Recorder()
    (c,) = controls(g, ["a"], rec)
    await run_all(c)
    assert rec.ran("a") == ["s", "t", "u"]
    assert not c.stack


async def test_decide_takes_an_enabled_next() -> None:
    """At a choice point only next behaviors whose precondition holds are candidates."""
    g = BehaviorGraph(
        [B("s", team=True, next=["x", "y"], points={"decide": "SF1"}), B("x", when="f > 1"), B("y", when="f <= 1")], "s"
    )
    for f, expected in ((0, "y"), (5, "x")):
        rec = Recorder()
        facts = Facts(g, f=f)
        (c,) = controls(g, ["a"], rec, conditions=facts, inbox=facts.inbox)
        await run_all(c)
        assert rec.ran("a") == ["s", expected]


async def test_waits_for_a_precondition_without_polling() -> None:
    """With no next behavior enabled the kernel sleeps until a fact change enables one."""
    g = BehaviorGraph([B("s", next=["x"]), B("x", when="go")], "s")
    rec = Recorder()
    facts = Facts(g, go=False)
    (c,) = controls(g, ["a"], rec, conditions=facts, inbox=facts.inbox)
    task = asyncio.get_running_loop().create_task(c.run())
    await facts.deciding_seen.wait()
    await settle()
    assert rec.ran("a") == ["s"] and not task.done()
    changes = facts.changes
    await settle()
    assert facts.changes == changes  # nothing asked for while idle: event driven
    await facts.set(go=True)
    async with asyncio.timeout(2):
        await task
    assert rec.ran("a") == ["s", "x"]


async def test_allocation_gives_each_robot_a_child_and_links_both_ways() -> None:
    """Allocate (SF2) splits three robots over three children and records the links."""
    g = BehaviorGraph(
        [
            B("p", team=True, children=["lead", "left", "right"], points={"allocate": "SF2"}),
            B("lead"),
            B("left"),
            B("right"),
        ],
        "p",
    )
    rec = Recorder()
    cs = controls(g, ["a", "b", "c"], rec)
    await run_all(*cs)
    assert [rec.ran(r) for r in "abc"] == [["lead"], ["left"], ["right"]]
    for c in cs:
        assert c.hierarchy.who("lead") == {"a"} and c.hierarchy.team_of("left") == "b"
        assert c.hierarchy.behaviors_of("c") == {"right"}
        assert c.hierarchy.team_of("p") == "team"


async def test_termination_condition_pops_descendants() -> None:
    """When a parent's termination condition holds, its running descendants are stopped."""
    g = BehaviorGraph([B("p", until="done", children=["c"], next=["q"]), B("c"), B("q")], "p")
    rec = Recorder({"c": forever})
    facts = Facts(g, done=False)
    (c,) = controls(g, ["a"], rec, conditions=facts, inbox=facts.inbox)
    task = asyncio.get_running_loop().create_task(c.run())
    await rec.started("a", "c")
    await facts.set(done=True)
    async with asyncio.timeout(2):
        await task
    assert rec.events == [("a", "run", "c"), ("a", "stop", "c"), ("a", "run", "q"), ("a", "stop", "q")]


async def test_sequential_cycle_repeats_a_behavior() -> None:
    """A sequential edge back to the same behavior repeats it until another is chosen."""
    g = BehaviorGraph(
        [B("s", team=True, when="n < 3", next=["s", "out"], points={"decide": "SF1"}), B("out", when="n >= 3")], "s"
    )

    async def count(frame: Frame, rec: Recorder) -> None:
        await facts.set(n=facts.values["n"] + 1)

    rec = Recorder({"s": count})
    facts = Facts(g, n=0)
    (c,) = controls(g, ["a"], rec, conditions=facts, inbox=facts.inbox)
    await run_all(c)
    assert rec.ran("a") == ["s", "s", "s", "out"]


async def test_chain_end_terminates_the_parent() -> None:
    """The end of a child chain terminates its parent (synchronized by S3), then the parent's next runs."""
    g = BehaviorGraph(
        [
            B("p", team=True, children=["c1"], next=["q"], points={"terminate": "S3"}),
            B("c1", next=["c2"]),
            B("c2"),
            B("q"),
        ],
        "p",
    )
    rec = Recorder()
    cs = controls(g, ["a", "b"], rec)
    await run_all(*cs)
    assert rec.ran("a") == ["c1", "c2", "q"] == rec.ran("b")


async def test_taskwork_error_ends_the_run() -> None:
    """An atomic behavior that raises ends the run with TaskworkError naming it."""

    async def boom(frame: Frame, rec: Recorder) -> None:
        raise RuntimeError("motor on fire")

    g = BehaviorGraph([B("s", next=["t"]), B("t")], "s")
    (c,) = controls(g, ["a"], Recorder({"t": boom}))
    with pytest.raises(TaskworkError, match=r"'t' failed.*motor on fire"):
        await run_all(c)


async def test_termination_counts_only_after_setup() -> None:
    """A fact reset in a behavior's setup is seen before its termination condition is judged."""
    g = BehaviorGraph([B("s", next=["t"]), B("t", until="seen >= 2", next=["u"]), B("u")], "s")
    rec = Recorder()
    facts = Facts(g, seen=2)  # stale: left over from an earlier behavior
    (c,) = controls(g, ["a"], rec, conditions=facts, inbox=facts.inbox)
    ran_t = asyncio.Event()

    class WithSetup:
        def __init__(self, frame: Frame) -> None:
            self.frame = frame

        async def setup(self) -> None:
            if self.frame.name == "t":
                await facts.set(seen=0)  # t starts by resetting what it counts

        async def run(self) -> None:
            rec.events.append(("a", "run", self.frame.name))
            if self.frame.name == "t":
                ran_t.set()
                await asyncio.Event().wait()

        async def stop(self) -> None:
            rec.events.append(("a", "stop", self.frame.name))

    c.line4._atomic = WithSetup
    task = asyncio.get_running_loop().create_task(c.run())
    await ran_t.wait()
    await settle()
    assert not task.done() and c.stack.top.name == "t"  # not ended by the stale value
    await facts.set(seen=2)
    async with asyncio.timeout(2):
        await task
    assert rec.ran("a") == ["s", "t", "u"]


async def test_a_bug_in_a_protocol_step_is_the_protocols_failure_and_its_fallback_runs() -> None:
    """A step that raises fails its protocol (logged with the traceback), so the fallback decides."""
    from dataclasses import replace

    import structlog

    from bite.interactions import Library, load
    from bite.interactions.sf8 import Ballots
    from bite.kernel import InteractionContext, Observer, Step

    class Broken(Step[Ballots]):
        async def run(self) -> None:
            raise RuntimeError("tally bug")

    sf8 = load("SF8")
    broken = replace(sf8, steps={**sf8.steps, "tally": Broken})

    class Lib(Library):
        def __call__(self, name: str):  # type: ignore[no-untyped-def]
            return broken if name == "SF8" else super().__call__(name)

    ended: list[tuple[str, object]] = []

    class Spy(Observer):
        def interaction_ended(self, run, ctx: InteractionContext, seconds: float, outcome: str) -> None:  # type: ignore[no-untyped-def]
            if run.depth == 0:
                ended.append((outcome, ctx.result))

    g = BehaviorGraph([B("s", team=True, next=["x", "y"], points={"decide": "SF8"}), B("x"), B("y")], "s")
    rec = Recorder()
    (c,) = controls(g, ["a"], rec, observer=Spy())
    c.resolve = Lib()
    with structlog.testing.capture_logs() as logs:
        await run_all(c)
    assert rec.ran("a") == ["s", "x"]  # the fallback (SF1's rule) chose x
    ((outcome, result),) = ended
    assert outcome.startswith("fallback: step 'tally' raised RuntimeError: tally bug") and "test_kernel.py:" in outcome
    assert getattr(result, "choice", None) == "x"
    failed = [e for e in logs if e["event"] == "protocol_step_failed"]
    assert failed and isinstance(failed[0]["exc_info"], RuntimeError)
