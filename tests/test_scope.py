"""Scoping is delivery: a subteam's traffic reaches its members only, and a late member catches up."""

from __future__ import annotations

import asyncio
import threading

import pytest

from bite.bus import Bus, BusConfig, BusEvents, Inform, RobotState
from bite.interactions.s3 import Done
from bite.interactions.sf8 import Vote
from bite.kernel import MembersChanged

from aibo_helpers import until

SQ = "a+b"  # a subteam an allocation made


async def next_message(ch):  # type: ignore[no-untyped-def]
    """The next protocol message of a channel, skipping membership changes."""
    while True:
        item = await asyncio.wait_for(ch.receive(), 5)
        if not isinstance(item, MembersChanged):
            return item


async def started(*buses: Bus, states: bool = False) -> None:
    await asyncio.gather(*(b.start(states=states) for b in buses))
    for b in buses:
        assert await b.membership.wait_for({x.robot for x in buses}, 10) == frozenset()


async def marker(sender: Bus, *receivers: Bus, n: int) -> None:
    """A message to the whole team from ``sender``, received by every one of ``receivers``: what was
    sent before it on the same link has arrived (or never will)."""
    chs = [r.open("team", f"mark~{n}") for r in receivers]
    await sender.open("team", f"mark~{n}").send(Done(sender=sender.robot, instance=f"mark~{n}"))
    for ch in chs:
        assert await next_message(ch) == Done(sender=sender.robot, instance=f"mark~{n}")


def configs(router: tuple[str, ...], shared: bool) -> list[BusConfig]:
    """a and b in one process's hub, c on its own session (shared), or all three on their own."""
    hub = BusConfig(connect=router, share_session=shared)
    return [hub, hub, BusConfig(connect=router)]


@pytest.mark.parametrize("shared", [False, True], ids=["own-sessions", "hub"])
async def test_a_subteam_is_heard_by_its_members_only_and_no_longer_once_left(
    router: tuple[str, ...], shared: bool
) -> None:
    """Facts told to subteam a+b reach b, never c; once b leaves a+b, the next ones reach no one."""
    heard: dict[str, list[object]] = {"b": [], "c": []}
    ca, cb, cc = configs(router, shared)
    a = Bus("m", "a", ca)
    b = Bus("m", "b", cb, events=BusEvents(inform=lambda team, m: heard["b"].append(m.facts["x"])))
    c = Bus("m", "c", cc, events=BusEvents(inform=lambda team, m: heard["c"].append(m.facts["x"])))
    await started(a, b, c)
    try:
        for bus in (a, b):
            bus.scope(["team", SQ])
        c.scope(["team"])
        a.inform(SQ, Inform(sender="a", facts={"x": 1}))
        await until(lambda: heard["b"] == [1], 5)
        await marker(a, c, n=1)
        assert heard["c"] == [] and c.counters.received_by_tag == {"s3.done": 1}  # the marker only
        assert SQ not in c.scopes and {SQ, "team"} <= b.scopes

        b.scope(["team"])
        assert SQ not in b.scopes
        a.inform(SQ, Inform(sender="a", facts={"x": 2}))
        await marker(a, b, c, n=2)
        assert heard["b"] == [1] and heard["c"] == []
    finally:
        await asyncio.gather(a.close(), b.close(), c.close())


@pytest.mark.parametrize("shared", [False, True], ids=["own-sessions", "hub"])
async def test_a_member_that_subscribes_late_gets_what_was_sent_before(router: tuple[str, ...], shared: bool) -> None:
    """a votes in a+b before b belongs to it; b joins: it asks, a answers, b's channel gets the vote
    once, and a copy of what b already had is dropped as a duplicate."""
    ca, cb, _ = configs(router, shared)
    a, b = Bus("m", "a", ca), Bus("m", "b", cb)
    await started(a, b)
    try:
        a.scope(["team", SQ])
        await a.open(SQ, "v~1").send(Vote(sender="a", choice="x", candidates=["x", "y"]))
        await marker(a, b, n=1)
        assert b.counters.received == 1  # not a member yet: the vote did not come
        b.scope(["team", SQ])
        await until(lambda: b.counters.replayed >= 1, 5)
        ch = b.open(SQ, "v~1")  # the answer waited in pending, as an early message does
        got = await next_message(ch)
        assert isinstance(got, Vote) and got.sender == "a" and got.choice == "x"
        assert a.counters.replies >= 1

        ch.close()
        await a.open(SQ, "v~2").send(Vote(sender="a", choice="y", candidates=["x", "y"]))
        await marker(a, b, n=2)  # b, a member now, has it (waiting for its instance to open)
        b.scope(["team"])
        b.scope(["team", SQ])  # b joins again: a answers with both votes, which b already has
        await until(lambda: b.counters.duplicates + b.counters.late >= 2, 5)
        ch2 = b.open(SQ, "v~2")
        assert [m.choice for m in ch2.queued() if not isinstance(m, MembersChanged)] == ["y"]  # once
        assert b.counters.duplicates == 1 and b.counters.late == 1  # v~2's copy, and v~1's (closed)
    finally:
        await asyncio.gather(a.close(), b.close())


@pytest.mark.parametrize("shared", [False, True], ids=["own-sessions", "hub"])
async def test_members_bound_together_never_miss_each_others_first_votes(router: tuple[str, ...], shared: bool) -> None:
    """An allocation binds a and b to a fresh subteam at once and both vote at once, ten times:
    each gets the other's vote every time (what zenoh did not deliver, the question brought)."""
    ca, cb, _ = configs(router, shared)
    a, b = Bus("m", "a", ca), Bus("m", "b", cb)
    await started(a, b)
    try:
        for i in range(10):
            sq = f"a+b.{i}"
            first, second = (a, b) if i % 2 else (b, a)
            chs = {}
            for bus in (first, second):
                bus.scope(["team", sq])
                chs[bus.robot] = ch = bus.open(sq, "v~1")
                await ch.send(Vote(sender=bus.robot, choice="x", candidates=["x"]))
            for robot, ch in chs.items():  # its own vote, and the other's
                senders = {(await next_message(ch)).sender for _ in range(2)}
                assert senders == {"a", "b"}, (i, robot)
                ch.close()
            for bus in (a, b):
                bus.scope(["team"])
    finally:
        await asyncio.gather(a.close(), b.close())


@pytest.mark.parametrize("shared", [False, True], ids=["own-sessions", "hub"])
async def test_states_reach_the_subteam_they_are_published_for_and_every_monitor(
    router: tuple[str, ...], shared: bool
) -> None:
    """a's state while it joins reaches a monitor only; while it works in a+b, b and the monitor
    (its final state too), never c; a state for the whole team (wide) reaches c too."""
    heard: dict[str, list[tuple[str, int]]] = {r: [] for r in ("b", "c", "monitor")}

    def events(r: str) -> BusEvents:
        return BusEvents(state=lambda s: heard[r].append((s.sender, s.seq)))

    ca, cb, cc = configs(router, shared)
    a, b, c = Bus("m", "a", ca), Bus("m", "b", cb, events=events("b")), Bus("m", "c", cc, events=events("c"))
    monitor = Bus("m", "monitor", BusConfig(connect=router), events=events("monitor"))
    await monitor.start(monitor_states=True, token=False)
    await started(a, b, c, states=True)
    try:
        a.publish_state(RobotState(sender="a", status="joining", seq=1))  # no stack yet: monitors only
        await until(lambda: ("a", 1) in heard["monitor"], 5)
        for bus in (a, b):
            bus.scope(["team", SQ])
        c.scope(["team"])
        a.publish_state(RobotState(sender="a", status="running", seq=2))
        a.publish_state(RobotState(sender="a", status="done", seq=3), final=True)
        a.publish_state(RobotState(sender="a", status="running", seq=4), wide=True)
        a.publish_state(RobotState(sender="a", status="done", seq=5), final=True, wide=True)
        # 4 and 5 went after 2 and 3 in their lanes (low, high): once c has them, it would have those
        await until(lambda: all({("a", 4), ("a", 5)} <= set(heard[r]) for r in heard), 5)
        assert {("a", 2), ("a", 3)} <= set(heard["b"]) and {("a", 2), ("a", 3)} <= set(heard["monitor"])
        assert sorted(heard["c"]) == [("a", 4), ("a", 5)] and ("a", 1) not in heard["b"]
    finally:
        await asyncio.gather(a.close(), b.close(), c.close(), monitor.close())


@pytest.mark.parametrize("shared", [False, True], ids=["own-sessions", "hub"])
async def test_a_mark_reaches_every_teammate_also_one_that_starts_later(router: tuple[str, ...], shared: bool) -> None:
    """A robot's marks (liveliness tokens) reach every teammate watching states, whatever its
    subteams, one that starts after they were made too; never the robot itself, nor a bus that
    does not watch states."""
    marks: dict[str, list[tuple[str, str, str]]] = {r: [] for r in ("a", "b", "c", "d")}

    def events(r: str) -> BusEvents:
        return BusEvents(mark=lambda robot, kind, value: marks[r].append((robot, kind, value)))

    ca, cb, cc = configs(router, shared)
    a, b = Bus("m", "a", ca, events=events("a")), Bus("m", "b", cb, events=events("b"))
    d = Bus("m", "d", BusConfig(connect=router), events=events("d"))
    await started(a, b, states=True)
    await d.start()
    c = Bus("m", "c", cc, events=events("c"))
    try:
        a.scope(["team", SQ])
        a.mark("spec", "robots=1a2b+behaviors=3c4d")
        a.mark("end", "done")
        want = [("a", "spec", "robots=1a2b+behaviors=3c4d"), ("a", "end", "done")]
        await until(lambda: sorted(marks["b"]) == sorted(want), 5)
        await c.start(states=True)  # after the marks were made: it learns them from zenoh's history
        await until(lambda: sorted(marks["c"]) == sorted(want), 5)
        b.mark("end", "failed")  # after it: a hears b's, then c does too
        await until(lambda: ("b", "end", "failed") in marks["a"] and ("b", "end", "failed") in marks["c"], 5)
        assert not [m for m in marks["a"] if m[0] == "a"] and marks["d"] == []
    finally:
        await asyncio.gather(a.close(), b.close(), c.close(), d.close())


@pytest.mark.slow
async def test_a_squad_member_receives_as_much_in_a_team_of_20_as_in_a_team_of_10() -> None:
    """Squads of 5 voting among themselves: what a member receives of team traffic does not grow with the team."""
    from bench import squads

    small, large = await squads.run(10), await squads.run(20)
    assert small["failed"] == large["failed"] == 0, (small.get("errors"), large.get("errors"))
    # the target: within 1.2x (a member may receive a copy it asked for after joining late)
    assert large["team_rx"] <= 1.2 * small["team_rx"] and large["team_rx_max"] <= 1.2 * small["team_rx_max"]


async def test_a_subteams_queryable_and_a_new_members_question_start_no_thread(router: tuple[str, ...]) -> None:
    """Declared at every allocation, a queryable and a question run their callbacks on zenoh's
    thread (zenoh-python would start a Python thread for each), and still answer and are answered."""
    a, b = Bus("m", "a", BusConfig(connect=router)), Bus("m", "b", BusConfig(connect=router))
    await started(a, b)
    try:
        a.scope(["team", SQ])
        await a.open(SQ, "v~1").send(Vote(sender="a", choice="x", candidates=["x", "y"]))
        await marker(a, b, n=1)  # the questions of the start (about the team) are answered by now
        ra, rb = a.carrier.replay, b.carrier.replay  # type: ignore[union-attr]
        heard = ra.questions
        before = set(threading.enumerate())
        queryable = rb.answer(SQ)
        rb.ask(b, SQ)
        assert set(threading.enumerate()) - before == set()
        await until(lambda: b.counters.replayed == 1, 5)  # a's queryable answered b's question with its vote
        assert ra.questions == heard + 1 and a.counters.replies == 1
        queryable.undeclare()
    finally:
        await asyncio.gather(a.close(), b.close())


async def test_a_robot_on_its_own_session_does_not_ask_itself(router: tuple[str, ...]) -> None:
    """Joining a subteam, a robot with a session of its own asks its teammates only: its own
    queryable never hears its question (it would only wake its loop to skip it); a teammate that
    sent nothing there answers without reading its log."""
    a, b = Bus("m", "a", BusConfig(connect=router)), Bus("m", "b", BusConfig(connect=router))
    await started(a, b)
    try:
        await marker(a, b, n=1)
        await marker(b, a, n=2)  # the questions of the start (about the team) are answered by now
        ra, rb = a.carrier.replay, b.carrier.replay  # type: ignore[union-attr]
        heard, skipped = (ra.questions, rb.questions), a.sent_log.skipped
        a.scope(["team", SQ])  # a asks too, and no one else is in a+b yet
        b.scope(["team", SQ])
        await until(lambda: ra.questions > heard[0], 5)  # b's question reached a
        await marker(b, a, n=3)
        assert (ra.questions, rb.questions) == (heard[0] + 1, heard[1])  # not a's, nor b's own
        assert ra.asked == rb.asked == 2  # the team's at the start, a+b's now
        assert a.sent_log.skipped == skipped + 1  # a sent nothing to a+b: it answered without reading its log
    finally:
        await asyncio.gather(a.close(), b.close())


@pytest.mark.parametrize("shared", [False, True], ids=["own-sessions", "hub"])
async def test_a_robots_own_singleton_subteam_costs_no_subscription_and_its_channel_still_works(
    router: tuple[str, ...], shared: bool
) -> None:
    """A subteam named after the robot is the robot alone: scoping into it declares nothing (no
    subscriber, no queryable, no question), and a channel there still hears the robot's own message."""
    ca, _, _ = configs(router, shared)
    a = Bus("m", "a", ca)
    await started(a)
    try:
        a.scope(["team"])
        before = a.counters.scopes
        a.scope(["team", "a"])  # an allocation gave a a child of its own
        assert a.scopes == {"team"} and a.counters.scopes == before
        ch = a.open("a", "solo~1")
        await ch.send(Done(sender="a", instance="solo~1"))
        assert await next_message(ch) == Done(sender="a", instance="solo~1")
        assert a.scopes == {"team"}
    finally:
        await a.close()
