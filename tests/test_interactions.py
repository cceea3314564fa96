"""The protocol library (in-memory tier): agreement, validity, message counts, termination."""

from __future__ import annotations

import asyncio

import pytest

from bite.interactions import load
from bite.interactions.s1 import Ballot, VoteCall, VoteResult
from bite.kernel import BehaviorGraph, InteractionTimeout

from kernel_helpers import B, Recorder, controls, settle
from memory import MemoryNet

ROBOTS = ["a", "b", "c"]


def vote_graph(protocol: str = "S1") -> BehaviorGraph:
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


async def test_s1_agreement_and_message_count() -> None:
    """S1: every member commits the caller's winner; a vote of N members costs N + 1 messages."""
    net = MemoryNet(ROBOTS)
    rec = Recorder()
    await asyncio.gather(*(c.run() for c in controls(vote_graph(), ROBOTS, rec, net)))
    assert {tuple(rec.ran(r)) for r in ROBOTS} == {("s", "x")}
    kinds = [type(m) for m in net.sent]
    assert kinds.count(VoteCall) == 1 and kinds.count(Ballot) == 2 and kinds.count(VoteResult) == 1
    assert len(net.sent) == len(ROBOTS) + 1


async def test_called_protocols_are_recursive_through_sf2() -> None:
    """S1's caller, SF4's leader, SF9's caller and S2's auctioneer are allocated by SF2 inside their graphs."""
    for name in ("S1", "SF4", "SF9", "S2"):
        assert load(name).uses() == {"SF2"}, name


async def test_s1_goes_on_without_a_dead_voter() -> None:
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


async def test_s1_falls_back_when_the_caller_is_lost() -> None:
    """Voters whose caller died fail over to the local rule (first enabled) and go on."""
    net = MemoryNet(ROBOTS)
    rec = Recorder()
    cs = controls(vote_graph(), ["b", "c"], rec, net, team=ROBOTS)  # a, the caller, never runs
    assert net.sent == []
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

    s1 = replace(load("S1"), timeout=0.2, fallback=None)

    class Lib(Library):
        def __call__(self, name: str):  # type: ignore[no-untyped-def]
            return s1 if name == "S1" else super().__call__(name)

    net = MemoryNet(ROBOTS)
    rec = Recorder()
    (caller,) = controls(vote_graph(), ["a"], rec, net, team=ROBOTS)  # b and c are alive but never vote
    caller.resolve = Lib()
    with pytest.raises(InteractionTimeout, match=r"S1 .*no result in 0.2 s"):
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


def choice_graph(protocol: str) -> BehaviorGraph:
    return BehaviorGraph(
        [B("s", team=True, next=["x", "y", "z"], points={"decide": protocol}), B("x"), B("y"), B("z")], "s"
    )


def alloc_graph(protocol: str) -> BehaviorGraph:
    return BehaviorGraph(
        [
            B("p", team=True, children=["lead", "left", "right"], points={"allocate": protocol}),
            B("lead"),
            B("left"),
            B("right"),
        ],
        "p",
    )


@pytest.mark.parametrize(
    ("protocol", "messages"),
    [("SF8", 3), ("SF4", 1), ("SF5", 4), ("SF7", 0), ("SF9", 2 * 3 + 1)],
)
async def test_deciding_protocols_agree_and_cost_what_they_say(protocol: str, messages: int) -> None:
    """Every member commits the same enabled candidate; the message count is the documented one."""
    net = MemoryNet(ROBOTS)
    rec = Recorder()
    async with asyncio.timeout(5):
        await asyncio.gather(*(c.run() for c in controls(choice_graph(protocol), ROBOTS, rec, net)))
    chosen = {rec.ran(r)[-1] for r in ROBOTS}
    assert len(chosen) == 1 and chosen <= {"x", "y", "z"}
    assert len(net.sent) == messages


@pytest.mark.parametrize(("protocol", "messages"), [("SF3", 3), ("SF6", 3), ("S2", 3 + 1)])
async def test_allocating_protocols_cover_the_children_alike(protocol: str, messages: int) -> None:
    """Each robot gets a different child, every member computes the same allocation."""
    net = MemoryNet(ROBOTS)
    rec = Recorder()
    cs = controls(
        alloc_graph(protocol),
        ROBOTS,
        rec,
        net,
        attributes={"a": {"color": "pink"}, "b": {"color": "blue"}, "c": {"color": "yellow"}},
    )
    async with asyncio.timeout(5):
        await asyncio.gather(*(c.run() for c in cs))
    got = {r: rec.ran(r)[-1] for r in ROBOTS}
    assert sorted(got.values()) == ["lead", "left", "right"]
    links = [{k: c.hierarchy.team_of(k) for k in ("lead", "left", "right")} for c in cs]
    assert links[0] == links[1] == links[2]
    assert len(net.sent) == messages
    if protocol == "SF6":  # by color: blue (b), pink (a), yellow (c)
        assert got == {"b": "lead", "a": "left", "c": "right"}


@pytest.mark.parametrize("protocol", ["SF9", "S2", "SF4"])
async def test_called_protocols_fall_back_when_the_caller_is_lost(protocol: str) -> None:
    """When the allocated caller / auctioneer / leader dies mid-protocol, the others fail over and go on."""
    graph = alloc_graph(protocol) if protocol == "S2" else choice_graph(protocol)
    point = "p~allocate~1" if protocol == "S2" else "s~decide~1"
    net = MemoryNet(ROBOTS)
    rec = Recorder()
    cs = controls(graph, ["b", "c"], rec, net, team=ROBOTS)  # a would be the caller: it never runs
    task = asyncio.gather(*(c.run() for c in cs))
    await net.opened("b", point)
    await net.opened("c", point)
    net.kill("a")
    async with asyncio.timeout(5):
        await task
    assert rec.ran("b") and rec.ran("c")


async def test_s3_and_sf8_go_on_without_a_dead_member() -> None:
    """Protocols that wait for every member stop waiting for one that dies."""
    net = MemoryNet(ROBOTS)
    rec = Recorder()
    cs = controls(choice_graph("SF8"), ["a", "b"], rec, net, team=ROBOTS)
    task = asyncio.gather(*(c.run() for c in cs))
    await net.opened("a", "s~decide~1")
    net.kill("c")
    async with asyncio.timeout(5):
        await task
    assert rec.ran("a")[-1] == rec.ran("b")[-1]


async def test_the_documented_example_protocol_runs(tmp_path) -> None:  # type: ignore[no-untyped-def]
    """The worked example of docs/interactions.md loads from the spec's folder and agrees among three robots."""
    import re
    import sys

    from bite.spec import load_team

    from conftest import ROOT

    doc = (ROOT / "docs" / "interactions.md").read_text()
    code = re.search(r"```python\n(# my_protocols.py.*?)```", doc, re.S)
    assert code is not None
    (tmp_path / "doc_protocols.py").write_text(code.group(1))
    spec = tmp_path / "spec.yaml"
    spec.write_text(
        "mission: m\nrobots: [{id: a}, {id: b}, {id: c}]\nfacts: {battery: {type: number, initial: 0.9}}\nstart: s\n"
        "behaviors:\n  s: {team: true, next: [x, y], decide: 'doc_protocols:BATTERY'}\n  x: {}\n  y: {}\n"
    )
    try:
        team = load_team(spec)
        net = MemoryNet(ROBOTS)
        rec = Recorder()
        async with asyncio.timeout(5):
            await asyncio.gather(*(c.run() for c in controls(team.graph, ROBOTS, rec, net)))
    finally:
        sys.modules.pop("doc_protocols", None)
    assert {rec.ran(r)[-1] for r in ROBOTS} == {"x"}  # batteries unknown to the fake: default 1.0, first candidate
    assert len(net.sent) == 3
