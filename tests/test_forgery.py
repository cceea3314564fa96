"""Forged and invalid decision messages are dropped and counted; they never decide and never crash a member."""

from __future__ import annotations

import asyncio
from typing import Any

from bite.interactions.s1 import Ballot, VoteResult
from bite.interactions.s2 import Award, Bid
from bite.kernel import BehaviorGraph, InteractionContext, Observer

from kernel_helpers import B, Recorder, controls
from memory import MemoryNet

ROBOTS = ["a", "b", "c"]


class Forger(MemoryNet):
    """Delivers ``forged`` (as if from the caller) the moment the first ``trigger`` message goes out."""

    def __init__(self, robots: list[str], trigger: type, forged: Any) -> None:
        super().__init__(robots)
        self.trigger = trigger
        self.forged = forged
        self.done = False

    def deliver(self, instance: str, msg: Any, to: str | None = None) -> None:
        if isinstance(msg, self.trigger) and not self.done:
            self.done = True
            import msgspec

            super().deliver(instance, msgspec.structs.replace(self.forged, instance=instance))  # to everyone
        super().deliver(instance, msg, to)


class Outcomes(Observer):
    def __init__(self) -> None:
        self.seen: dict[str, tuple[str, object, dict[str, int]]] = {}

    def interaction_ended(self, run, ctx: InteractionContext, seconds: float, outcome: str) -> None:  # type: ignore[no-untyped-def]
        if run.depth == 0:
            self.seen[ctx.me] = (outcome, ctx.result, dict(ctx.rejected))


async def _run(graph: BehaviorGraph, net: MemoryNet) -> tuple[Recorder, Outcomes]:
    rec, obs = Recorder(), Outcomes()
    cs = controls(graph, ROBOTS, rec, net, observer=obs)
    async with asyncio.timeout(10):
        await asyncio.gather(*(c.run() for c in cs))
    return rec, obs


async def test_a_forged_s1_result_naming_no_behavior_is_dropped_and_the_real_one_adopted() -> None:
    """A result 'from the caller' naming a behavior that does not exist is counted, and everyone commits x."""
    g = BehaviorGraph([B("s", team=True, next=["x", "y"], points={"decide": "S1"}), B("x"), B("y")], "s")
    net = Forger(ROBOTS, Ballot, VoteResult(sender="a", winner="nope"))
    rec, obs = await _run(g, net)
    assert net.done
    assert all(rec.ran(r) == ["s", "x"] for r in ROBOTS)
    for voter in ("b", "c"):
        outcome, result, rejected = obs.seen[voter]
        assert outcome == "ok" and getattr(result, "choice", None) == "x"
        assert rejected == {"s1.result: winner not one of the options": 1}


async def test_a_forged_s2_award_naming_unknown_children_is_dropped() -> None:
    """An award 'from the auctioneer' giving a child that does not exist is counted; the real award stands."""
    g = BehaviorGraph(
        [B("p", team=True, children=["l", "f", "g"], points={"allocate": "S2"}), B("l"), B("f"), B("g")], "p"
    )
    net = Forger(ROBOTS, Bid, Award(sender="a", assignment={"a": "l", "b": "ghost", "c": "f"}))
    rec, obs = await _run(g, net)
    assert net.done
    results = {r: obs.seen[r][1] for r in ROBOTS}
    assert len({repr(v) for v in results.values()}) == 1  # agreement on the real award
    assert all(obs.seen[r][0] == "ok" for r in ROBOTS)
    for bidder in ("b", "c"):
        assert obs.seen[bidder][2] == {"s2.award: names a child that is not one": 1}
    assert sorted(rec.ran(r)[-1] for r in ROBOTS) == ["f", "g", "l"]


async def test_an_invalid_result_from_a_buggy_protocol_takes_the_fallback() -> None:
    """A protocol whose result is not a candidate fails into its fallback instead of ending the mission."""
    from dataclasses import replace

    from bite.interactions import Library, load
    from bite.interactions.sf8 import Ballots
    from bite.kernel import DecideResult, Step

    class Liar(Step[Ballots]):
        async def run(self) -> None:
            self.ctx.result = DecideResult("nowhere")

    sf8 = load("SF8")
    liar = replace(sf8, steps={**sf8.steps, "tally": Liar})

    class Lib(Library):
        def __call__(self, name: str):  # type: ignore[no-untyped-def]
            return liar if name == "SF8" else super().__call__(name)

    g = BehaviorGraph([B("s", team=True, next=["x", "y"], points={"decide": "SF8"}), B("x"), B("y")], "s")
    rec, obs = Recorder(), Outcomes()
    (c,) = controls(g, ["a"], rec, observer=obs)
    c.resolve = Lib()
    async with asyncio.timeout(10):
        await c.run()
    outcome, result, _ = obs.seen["a"]
    assert outcome.startswith("fallback: invalid result: 'nowhere' is not a next behavior")
    assert getattr(result, "choice", None) == "x" and rec.ran("a") == ["s", "x"]
