"""The protocol library (in-memory tier): agreement, validity, message counts, termination."""

from __future__ import annotations

import asyncio
import importlib
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from bite import Interaction, ProtocolError, Step
from bite.bus import Codec
from bite.interactions import BUILTIN, load
from bite.interactions.base import chain, node
from bite.interactions.s1 import Ballot, Vote, VoteCall, VoteResult
from bite.kernel import BehaviorGraph, InteractionTimeout, NoState, Observer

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


def test_choices_are_the_points_whole_list_on_every_member_and_the_documented_fallback_uses_them(tmp_path) -> None:  # type: ignore[no-untyped-def]
    """ctx.candidates is each member's own enabled list; ctx.choices is the point's full list in
    graph order, alike on every member: the docs' fallback reads it, so members whose enabled
    lists differ still fall back to one result (with candidates, a=x and b=y: a split)."""
    import re

    from bite.kernel import DecideResult, InteractionContext

    from conftest import ROOT

    doc = (ROOT / "docs" / "interactions.md").read_text()
    code = re.search(r"```python\n(# my_protocols.py.*?)```", doc, re.S)
    assert code is not None
    (tmp_path / "doc_protocols.py").write_text(code.group(1))
    sys.path.insert(0, str(tmp_path))
    try:
        battery = importlib.import_module("doc_protocols").BATTERY
    finally:
        sys.path.remove(str(tmp_path))
        sys.modules.pop("doc_protocols", None)
    point = B("s", team=True, next=["x", "y", "z"])
    seen = {"a": ("x", "z"), "b": ("y",)}  # what each member's world model enables
    ctxs = {
        me: InteractionContext(
            protocol="BATTERY",
            kind="decide",
            instance="s~decide~1",
            me=me,
            members=frozenset(seen),
            subteam="team",
            behavior=point,
            channel=None,  # type: ignore[arg-type]  # a fallback sends nothing
            state=battery.new_state(),
            candidates=enabled,
        )
        for me, enabled in seen.items()
    }
    assert {me: c.choices for me, c in ctxs.items()} == {"a": ("x", "y", "z"), "b": ("x", "y", "z")}
    assert {me: battery.fallback(c) for me, c in ctxs.items()} == {"a": DecideResult("x"), "b": DecideResult("x")}
    assert {c.candidates[0] for c in ctxs.values()} == {"x", "y"}  # the old fallback's trap


# -- protocols are checked when they are built; messages register themselves -------------------

BROKEN = Path(__file__).parent / "userpkg" / "broken_protocols.py"


def declaring_line(path: Path, text: str) -> int:
    """The 1-based line of ``path`` that starts with ``text``."""
    return next(i for i, line in enumerate(path.read_text().splitlines(), 1) if line.startswith(text))


@pytest.fixture
def user_folder(tmp_path: Path) -> Iterator[Path]:
    """A folder on sys.path for user modules; the modules imported from it are forgotten after."""
    sys.path.insert(0, str(tmp_path))
    before = set(sys.modules)
    try:
        yield tmp_path
    finally:
        sys.path.remove(str(tmp_path))
        for name in set(sys.modules) - before:
            if getattr(sys.modules[name], "__file__", "") and str(tmp_path) in str(sys.modules[name].__file__):
                del sys.modules[name]


def test_a_node_without_a_step_fails_at_import(user_folder: Path) -> None:
    """Importing a protocol whose graph node has no step raises ProtocolError naming protocol, node, file, line."""
    (user_folder / "no_step_protocols.py").write_text(BROKEN.read_text())
    with pytest.raises(ProtocolError) as info:
        importlib.import_module("no_step_protocols")
    err = info.value
    line = declaring_line(BROKEN, "BROKEN = Interaction(")
    assert (err.protocol, err.node) == ("BROKEN", "choose")
    assert err.file.endswith("no_step_protocols.py") and err.line == line
    assert f"no_step_protocols.py:{line}: protocol 'BROKEN': node 'choose' has neither a step" in str(err)


def test_a_step_naming_a_missing_node_fails() -> None:
    """A step keyed by a name that is no node of the graph is refused, with the step, its class and a suggestion."""
    with pytest.raises(ProtocolError) as info:
        Interaction(
            "TYPO",
            "decide",
            BehaviorGraph(chain("share", "choose"), "share"),
            {"share": Step, "choose": Step, "chose": Step},
        )
    assert info.value.step == "chose"
    assert "protocol 'TYPO': step 'chose' (Step) names no node of the graph (did you mean 'choose'?)" in str(info.value)
    assert Path(info.value.file).name == "test_interactions.py"  # the declaration, not the kernel


def test_construction_lists_every_mistake_at_once() -> None:
    """Dangling edges, steps on composite nodes, non-step classes and a bad timeout are all listed in one error."""
    graph = BehaviorGraph(
        [node("root", children=("a", "b")), node("a", next=("gone",)), node("b", points={"allocate": "SF2"})], "root"
    )
    with pytest.raises(ProtocolError) as info:
        Interaction("MANY", "decide", graph, {"root": Step, "a": Step, "b": int}, timeout=0)  # type: ignore[dict-item]
    text = str(info.value)
    for needle in (
        "timeout 0 must be positive",
        "node 'a' lists 'gone' in next, which is not a node",
        "node 'b' binds an allocate point but has 0 child(ren)",
        "step 'root' (Step) is bound to node 'root', which has children, so it would never run",
        "step 'b' (int) is not a Step class",
    ):
        assert needle in text, text


def test_a_step_written_for_another_state_is_refused() -> None:
    """A Step[Vote] in a protocol whose state is not a Vote fails when the protocol is built."""
    from bite.interactions.s1 import Cast, Vote

    with pytest.raises(ProtocolError, match=r"step 'rule' \(Cast\) works on Vote but the protocol's state is NoState"):
        Interaction("WRONG", "decide", BehaviorGraph([node("rule")], "rule"), {"rule": Cast})
    ok = Interaction("RIGHT", "decide", BehaviorGraph([node("rule")], "rule"), {"rule": Cast}, Vote)
    assert ok.new_state() == Vote() and ok.new_state() is not ok.new_state()  # fresh per instance
    assert isinstance(load("SF1").new_state(), NoState)  # a single-step protocol shares nothing


def test_every_builtin_protocol_declares_its_state() -> None:
    """Each built-in builds, and its state is a fresh object of the type its steps declare (no shared dict)."""
    for name in BUILTIN:
        it = load(name)
        state = it.new_state()
        assert state is not it.new_state(), name  # one per instance, never shared
        assert not isinstance(state, dict), name


async def test_steps_share_the_typed_state_of_their_instance() -> None:
    """Two decisions of S1 run back to back each get their own Vote; the caller's tally lives in it."""
    seen: list[object] = []

    class Spy(Observer):
        def interaction_ended(self, control, ctx, seconds, outcome) -> None:  # type: ignore[no-untyped-def]
            if control.depth == 0:
                seen.append(ctx.state)

    g = BehaviorGraph(
        [
            B("s", team=True, next=["x", "y"], points={"decide": "S1"}),
            B("x", team=True, next=["p", "q"], points={"decide": "S1"}),
            B("y"),
            B("p"),
            B("q"),
        ],
        "s",
    )
    net = MemoryNet(ROBOTS)
    cs = controls(g, ROBOTS, Recorder(), net, observer=Spy())
    async with asyncio.timeout(5):
        await asyncio.gather(*(c.run() for c in cs))
    votes = [v for v in seen if isinstance(v, Vote)]
    assert len(votes) == len(seen) == 2 * len(ROBOTS)
    assert len({id(v) for v in votes}) == len(votes)  # one state per instance and robot
    tallies = [v.ballots for v in votes if len(v.ballots) == len(ROBOTS)]  # the caller's, once per decision
    assert len(tallies) == 2 and all(set(t) == set(ROBOTS) for t in tallies)


def test_a_declared_message_class_is_decoded_without_register() -> None:
    """Declaring a Message subclass is enough: a codec made before the class decodes it; register() is gone."""
    import bite.bus
    from bite.bus import Codec, Message, declared

    codec = Codec()
    codec.decode(codec.encode(Ballot(sender="a", choice="x")))  # its decoder is built now

    class Ping(Message, frozen=True, kw_only=True, tag="test.ping"):
        """Declared after the codec built its decoder."""

        n: int

    assert codec.decode(codec.encode(Ping(sender="a", n=7))) == Ping(sender="a", n=7)
    assert declared()["test.ping"] is Ping
    assert not hasattr(bite.bus, "register") and "register" not in bite.bus.__all__


def test_a_duplicate_message_tag_is_refused_when_declared() -> None:
    """A second message class with a tag already taken raises ProtocolError naming both classes."""
    from bite.bus import Message

    with pytest.raises(ProtocolError, match=r"tag 's1.call' is declared twice: by bite.interactions.s1.VoteCall"):

        class Call(Message, frozen=True, kw_only=True, tag="s1.call"):
            """Clashes with S1's call."""

    assert type(Codec().decode(Codec().encode(VoteCall(sender="a", candidates=["x"])))) is VoteCall


def test_bite_check_reports_a_protocol_construction_error(tmp_path: Path) -> None:
    """`bite check` names the spec entry (path and line) and the protocol's own file and line, and exits 2."""
    from typer.testing import CliRunner

    from bite_cli.main import app

    (tmp_path / "check_protocols.py").write_text(BROKEN.read_text())
    spec = tmp_path / "spec.yaml"
    spec.write_text(
        "mission: m\nrobots: [{id: a}, {id: b}]\nstart: s\n"
        "behaviors:\n  s: {team: true, next: [x, y], decide: 'check_protocols:BROKEN'}\n  x: {}\n  y: {}\n"
    )
    try:
        result = CliRunner().invoke(app, ["check", str(spec)])
    finally:
        sys.modules.pop("check_protocols", None)
    line = declaring_line(BROKEN, "BROKEN = Interaction(")
    assert result.exit_code == 2, result.output
    assert "1 problem" in result.output
    assert "behaviors.s.decide (line 5): interaction 'check_protocols:BROKEN' does not build:" in result.output
    assert f"check_protocols.py:{line}: protocol 'BROKEN': node 'choose' has neither a step" in result.output
    assert "step 'chose' (Choose) names no node" in result.output


def test_any_import_error_of_a_protocol_module_is_a_lookup_error_with_its_line(user_folder: Path) -> None:
    """A user protocol module that raises at import (here a KeyError) is reported with the file and line."""
    (user_folder / "raising_protocols.py").write_text('TABLE = {}\nX = TABLE["missing"]\n')
    with pytest.raises(LookupError) as info:
        load("raising_protocols:X")
    assert "interaction 'raising_protocols:X' does not import:" in str(info.value)
    assert "raising_protocols.py:2: KeyError: 'missing'" in str(info.value)


async def test_a_protocol_that_does_not_talk_opens_nothing_on_the_bus() -> None:
    """SF1 and SF2 (talks=False) run without asking the channel factory for a channel."""
    from bite.interactions import Library
    from bite.kernel import Behavior, BehaviorGraph, Control, Point, TeamHierarchy

    class NoChannels:
        def open(self, subteam: str, instance: str) -> object:
            raise AssertionError(f"a channel was opened for {instance}")

    class Leaf:
        def __init__(self, frame: object) -> None:
            pass

        async def run(self) -> None:
            return None

        async def stop(self) -> None:
            return None

    graph = BehaviorGraph(
        [
            Behavior("s", team=True, children=("l", "f"), points={"allocate": Point("allocate", "SF2")}),
            Behavior("l", next=("x", "y"), points={"decide": Point("decide", "SF1")}),
            Behavior("f"),
            Behavior("x"),
            Behavior("y"),
        ],
        "s",
    )
    control = Control(graph, TeamHierarchy(["a"]), "a", resolve=Library(), atomic=Leaf, channels=NoChannels())
    async with asyncio.timeout(10):
        await control.run()
    assert control.runs.get("x") == 1  # SF2 gave a the first child, SF1 chose x after it
