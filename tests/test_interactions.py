"""The protocols SF1, SF2, SF8 and S3 (in-memory tier): agreement, validity, termination."""

from __future__ import annotations

import asyncio

import pytest

from bite.interactions import load
from bite.interactions.sf8 import Ballot, VoteCall, VoteResult
from bite.kernel import BehaviorGraph, InteractionTimeout

from kernel_helpers import B, Recorder, controls, settle
from memory import MemoryNet

ROBOTS = ["a", "b", "c"]


def vote_graph(protocol: str = "SF8") -> BehaviorGraph:
    return BehaviorGraph(
        [B("s", team=True, next=["x", "y"], points={"decide": protocol}), B("x"), B("y")],
        "s",
    )


async def test_sf1_and_sf2_send_nothing() -> None:
    """SF1 and SF2 decide and allocate without a single message."""
    g = BehaviorGraph(
        [
            B("s", team=True, next=["p", "y"], points={"decide": "SF1"}),
            B("p", team=True, children=["l", "f"], points={"allocate": "SF2"}),
            B("l"),
            B("f"),
            B("y"),
        ],
        "s",
    )
    net = MemoryNet(ROBOTS)
    rec = Recorder()
    await asyncio.gather(*(c.run() for c in controls(g, ROBOTS, rec, net)))
    assert net.sent == []
    assert [rec.ran(r) for r in ROBOTS] == [["s", "l"], ["s", "f"], ["s", "l"]]
    assert not load("SF1").talks and not load("SF2").talks


async def test_sf8_agreement_and_message_count() -> None:
    """Every member commits the caller's winner; a vote of N members costs N + 1 messages."""
    net = MemoryNet(ROBOTS)
    rec = Recorder()
    await asyncio.gather(*(c.run() for c in controls(vote_graph(), ROBOTS, rec, net)))
    assert {tuple(rec.ran(r)) for r in ROBOTS} == {("s", "x")}
    kinds = [type(m) for m in net.sent]
    assert kinds.count(VoteCall) == 1 and kinds.count(Ballot) == 2 and kinds.count(VoteResult) == 1
    assert len(net.sent) == len(ROBOTS) + 1


async def test_sf8_is_recursive_through_sf2() -> None:
    """SF8's caller role is itself allocated by an interaction (SF2) bound inside its graph."""
    assert load("SF8").uses() == {"SF2"}


async def test_sf8_goes_on_without_a_dead_voter() -> None:
    """A voter that dies before voting is dropped from the wait set; the vote still ends."""
    net = MemoryNet(ROBOTS)
    rec = Recorder()
    cs = controls(vote_graph(), ["a", "b"], rec, net, team=ROBOTS)  # c never runs
    task = asyncio.gather(*(c.run() for c in cs))
    await rec.started("a", "s")
    net.kill("c")
    async with asyncio.timeout(3):
        await task
    assert rec.ran("a") == ["s", "x"] == rec.ran("b")
    assert [type(m) for m in net.sent] == [VoteCall, Ballot, VoteResult]


async def test_sf8_falls_back_when_the_caller_is_lost() -> None:
    """Voters whose caller died fail over to the local rule (first enabled) and go on."""
    net = MemoryNet(ROBOTS)
    rec = Recorder()
    cs = controls(vote_graph(), ["b", "c"], rec, net, team=ROBOTS)  # a, the caller, never runs
    task = asyncio.gather(*(c.run() for c in cs))
    await net.opened("b", "s~decide~1")
    await net.opened("c", "s~decide~1")
    net.kill("a")  # mid-protocol: the voters were allocated to wait for a's call
    async with asyncio.timeout(3):
        await task
    assert rec.ran("b") == ["s", "x"] == rec.ran("c")
    assert not any(isinstance(m, VoteResult) for m in net.sent)


async def test_s3_waits_for_every_member() -> None:
    """S3 holds every member at the end of the behavior until the slowest is done."""
    g = BehaviorGraph([B("p", team=True, children=["w"], next=["q"], points={"terminate": "S3"}), B("w"), B("q")], "p")
    gates = {r: asyncio.Event() for r in ROBOTS}
    gates["a"].set()
    gates["b"].set()

    class Gated(Recorder):
        def atomic(self, robot: str):  # type: ignore[no-untyped-def]
            self.scripts = {"w": lambda frame, rec: gates[robot].wait()}
            return super().atomic(robot)

    rec = Gated()
    net = MemoryNet(ROBOTS)
    task = asyncio.gather(*(c.run() for c in controls(g, ROBOTS, rec, net)))
    for r in ROBOTS:
        await rec.started(r, "w")
    await settle(200)
    assert not any("q" in rec.ran(r) for r in ROBOTS)  # a and b wait for c
    gates["c"].set()
    async with asyncio.timeout(3):
        await task
    assert all(rec.ran(r) == ["w", "q"] for r in ROBOTS)
    assert len(net.sent) == len(ROBOTS)  # one "done" each


async def test_timeout_is_a_typed_failure_without_fallback() -> None:
    """An interaction with no fallback that times out raises InteractionTimeout."""
    from dataclasses import replace

    from bite.interactions import Library

    sf8 = replace(load("SF8"), timeout=0.2, fallback=None)

    class Lib(Library):
        def __call__(self, name: str):  # type: ignore[no-untyped-def]
            return sf8 if name == "SF8" else super().__call__(name)

    net = MemoryNet(ROBOTS)
    rec = Recorder()
    (caller,) = controls(vote_graph(), ["a"], rec, net, team=ROBOTS)  # b and c are alive but never vote
    caller.resolve = Lib()
    with pytest.raises(InteractionTimeout, match=r"SF8 .*no result in 0.2 s"):
        await caller.run()


async def test_user_protocol_from_outside_the_package(write_spec) -> None:  # type: ignore[no-untyped-def]
    """A spec can name a protocol of the user's own module; its steps see their decision id."""
    from bite.spec import load_team

    import my_protocols

    spec = write_spec(
        "mission: m\nrobots: [{id: a}]\nstart: s\nbehaviors:\n"
        "  s: {team: true, next: [x, y], decide: my_protocols:LAST}\n  x: {}\n  y: {}\n"
    )
    team = load_team(spec)
    rec = Recorder()
    (c,) = controls(team.graph, ["a"], rec)
    await c.run()
    assert rec.ran("a") == ["s", "y"]
    assert my_protocols.SEEN[-1] == "s~decide~1"
