"""The world model: fact merging, condition truths for the kernel, Algorithm 2 informs."""

from __future__ import annotations

import asyncio

import structlog

from bite.bus.messages import Inform
from bite.kernel import BehaviorGraph, BehaviorStack, Truths
from bite.worldmodel import FactDecl, FactStore, WorldModel

from kernel_helpers import B


def test_store_merge_policies() -> None:
    """A teammate's value combines by the fact's policy; local values replace."""
    s = FactStore({"p": FactDecl(merge="max"), "q": FactDecl(merge="min"), "r": FactDecl()})
    assert s.set("p", 10) and s.view["p"] == 10
    assert not s.set("p", 5, source="b")  # max keeps 10
    assert s.set("p", 30, source="b") and s.source("p") == "b"
    assert not s.set("p", 20)  # our own 20 does not undo b's 30...
    assert s.set("p", 40) and s.source("p") == "local"  # ...until it passes it
    s.set("q", 5)
    assert not s.set("q", 9, source="b")  # min keeps 5
    assert s.set("r", 1, source="b") and s.view["r"] == 1  # latest takes it


def test_store_refuses_undeclared_and_mistyped() -> None:
    """Undeclared facts and values of the wrong type are refused, each name logged once."""
    s = FactStore({"n": FactDecl("number"), "flag": FactDecl("bool")})
    with structlog.testing.capture_logs() as logs:
        assert not s.set("typo", 1)
        assert not s.set("typo", 2)
        assert not s.set("n", "three")
        assert not s.set("flag", 1)
    refused = [(e["fact"], e["reason"]) for e in logs if e["event"] == "fact_refused"]
    assert refused == [("typo", "not declared"), ("n", "'three' is not a number"), ("flag", "1 is not a bool")]


class Harness:
    def __init__(self, graph: BehaviorGraph, members: frozenset[str] = frozenset({"a", "b"})) -> None:
        self.graph = graph
        self.truths: asyncio.Queue[Truths] = asyncio.Queue()
        self.sent: list[tuple[str, Inform]] = []
        store = FactStore({"f": FactDecl(), "g": FactDecl()})
        self.wm = WorldModel(graph, store, "a", post=self.truths.put, inform=lambda t, m: self.sent.append((t, m)))
        self.stack = BehaviorStack()
        self.members = members

    async def push(self, name: str, version: int) -> Truths:
        self.stack.push(self.graph[name], "team", self.members)
        await self.wm.stack_changed(self.stack.frames, version, None)
        return await self.truths.get()


async def test_truths_follow_the_stack_and_the_facts() -> None:
    """The kernel gets the truth of every watched condition after each stack change and fact change."""
    g = BehaviorGraph([B("s", until="f >= 3", next=["x"]), B("x", when="g == 1")], "s")
    h = Harness(g)
    async with asyncio.TaskGroup() as tg:
        task = tg.create_task(h.wm.run())
        first = await h.push("s", 1)
        assert first == Truths(1, frozenset())
        h.wm.offer({"f": 5})
        assert await h.truths.get() == Truths(1, frozenset({("until", "s")}))
        h.wm.offer({"g": 1})
        assert await h.truths.get() == Truths(1, frozenset({("until", "s"), ("when", "x")}))
        task.cancel()


async def test_algorithm2_informs_the_subteam_and_does_not_echo() -> None:
    """A locally caused termination informs the behavior's subteam with the facts; a reported one does not."""
    g = BehaviorGraph([B("s", until="f >= 3")], "s")
    h = Harness(g)
    async with asyncio.TaskGroup() as tg:
        task = tg.create_task(h.wm.run())
        await h.push("s", 1)
        h.wm.offer({"f": 3})
        await h.truths.get()
        assert len(h.sent) == 1
        team, msg = h.sent[0]
        assert team == "team" and msg.facts == {"f": 3} and msg.behavior == "s" and msg.reason == "until"
        h.wm.offer({"f": 0})
        await h.truths.get()
        h.wm.offer({"f": 7}, source="b")  # told by b: believed, not echoed
        await h.truths.get()
        assert len(h.sent) == 1
        task.cancel()


async def test_no_inform_for_a_singleton_subteam() -> None:
    """A behavior run by this robot alone informs nobody."""
    g = BehaviorGraph([B("s", until="f >= 3")], "s")
    h = Harness(g, frozenset({"a"}))
    async with asyncio.TaskGroup() as tg:
        task = tg.create_task(h.wm.run())
        await h.push("s", 1)
        h.wm.offer({"f": 3})
        await h.truths.get()
        assert h.sent == []
        task.cancel()


def test_full_inbox_drops_and_counts() -> None:
    """Fact offers beyond the bounded inbox are dropped and counted, never block."""
    g = BehaviorGraph([B("s")], "s")

    async def ignore(truths: Truths) -> None:
        return None

    wm = WorldModel(g, FactStore({"f": FactDecl()}), "a", post=ignore, queue_size=2)
    assert wm.offer({"f": 1}) and wm.offer({"f": 2})
    assert not wm.offer({"f": 3})
    assert wm.dropped == 1


async def test_broadcast_baseline_sends_every_local_change_to_the_team() -> None:
    """The broadcast-everything baseline informs the whole team of every local change, nothing focused."""
    g = BehaviorGraph([B("s", until="f >= 3")], "s")
    h = Harness(g)
    h.wm.mode = "broadcast"
    async with asyncio.TaskGroup() as tg:
        task = tg.create_task(h.wm.run())
        await h.push("s", 1)
        for v in (1, 2, 3):
            h.wm.offer({"f": v})
        h.wm.offer({"g": 5}, source="b")  # a teammate's fact is not rebroadcast
        await h.truths.get()  # f >= 3 now holds: the batch was processed
        task.cancel()
    assert [(t, m.facts, m.reason) for t, m in h.sent] == [
        ("team", {"f": 1}, "broadcast"),
        ("team", {"f": 2}, "broadcast"),
        ("team", {"f": 3}, "broadcast"),
    ]


def test_local_facts_ignore_teammates() -> None:
    """A 'local' fact (this robot's own perception) never takes a teammate's value."""
    s = FactStore({"seen": FactDecl(merge="local")})
    assert not s.set("seen", 2, source="b")
    assert s.set("seen", 1) and s.view["seen"] == 1


async def test_algorithm3_helps_other_subteams_once() -> None:
    """A robot not running 'lead' that sees lead's termination come true tells lead's subteam, once."""
    g = BehaviorGraph([B("walk", children=["lead", "follow"]), B("lead", until="f >= 3"), B("follow")], "walk")
    h = Harness(g)
    h.wm._links = lambda: [("a", "follow"), ("b", "lead")]
    h.wm._team_of = lambda t: frozenset({t})
    async with asyncio.TaskGroup() as tg:
        task = tg.create_task(h.wm.run())
        h.stack.push(g["walk"], "team", frozenset({"a", "b"}))
        await h.push("follow", 1)
        h.wm.offer({"f": 5})  # a's own sensing says lead should end
        h.wm.offer({"f": 6})  # still true: no second helpful inform while it holds
        h.wm.offer({"g": 1})
        await h.push("follow", 2)  # a stack change makes the world model evaluate (and post) again
        task.cancel()
    helpful = [(t, m.behavior, m.reason) for t, m in h.sent if m.reason.startswith("helpful")]
    assert helpful == [("b", "lead", "helpful-until")]
