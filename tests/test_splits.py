"""Splits (members committing different results for one decision) are detected, named and fail the run."""

from __future__ import annotations

import asyncio
from pathlib import Path

import pytest

from bite.spec import load_team
from bite.team.display import summary
from bite.team.runner import run_team, team_config

SPEC = """\
mission: split
robots: [{{id: a}}, {{id: b}}, {{id: c}}]
facts:
  lucky: {{type: number, merge: local}}
settings: {{on_split: {policy}}}
start: s
behaviors:
  s: {{team: true, taskwork: "tasks:Mark", next: [x, y], decide: SF1}}
  x: {{taskwork: "tasks:Done", when: "lucky == 1"}}
  y: {{taskwork: "tasks:Done", when: "lucky == 0"}}
"""

TASKS = """\
from bite import Taskwork


class Mark(Taskwork):
    async def run(self):
        self.ctx.set_fact("lucky", 1 if self.ctx.me == "a" else 0)  # a sees another world


class Done(Taskwork):
    async def run(self):
        return
"""


@pytest.mark.parametrize("policy", ["fail", "warn"])
async def test_members_that_commit_differently_are_reported_as_a_split(tmp_path: Path, policy: str) -> None:
    """SF1 on different local facts splits a from b and c: the summary names the instance and each result."""
    (tmp_path / "spec.yaml").write_text(SPEC.format(policy=policy))
    (tmp_path / "tasks.py").write_text(TASKS)
    team = load_team(tmp_path / "spec.yaml")
    async with asyncio.timeout(60):
        report = await run_team(team, team_config(team, driver={"kind": "kinematic"}, speed=10))
    assert report.splits == ["s~decide~1: a=x, b=y, c=y"]
    # live too: each member's decision record went to the next in the ring a -> b -> c -> a, so b
    # (a's x against its y) and a (c's y against its x) saw the split themselves; c (b's y) did not
    seen = {r.robot for r in report.reports if r.stats is not None and any("s~decide~1" in x for x in r.stats.splits)}
    assert {"a", "b"} <= seen
    text = summary(report)
    assert "SPLITS              1 decision(s) committed differently" in text and "s~decide~1: a=x, b=y, c=y" in text
    if policy == "fail":
        assert not report.ok  # the team's check is authoritative; members see it live only if still running
    else:
        assert report.ok and all(r.status == "done" for r in report.reports)


def test_a_member_sees_a_split_live_from_a_teammates_state() -> None:
    """The team watch compares a teammate's recent commits with this robot's, in either order of arrival."""
    from bite.agent.teamwatch import TeamWatch
    from bite.bus import RobotState

    w = TeamWatch("a", ["a", "b", "c"], bus=None)  # type: ignore[arg-type]  # comparisons only
    w.committed("i1", "x")
    w.on_state(RobotState(sender="b", status="running", recent={"i1": "x", "i2": "y"}))
    assert w.splits == {}
    w.on_state(RobotState(sender="c", status="running", recent={"i1": "y"}))  # c disagrees on i1
    w.committed("i2", "z")  # b's commit for i2 arrived before ours
    assert w.split_list() == ["i1: a=x, b=x, c=y", "i2: a=z, b=y"]


async def test_a_robot_a_teammate_says_it_dropped_stops_naming_itself() -> None:
    """A teammate's state listing this robot as dropped ends its mission with an error naming it."""
    from bite.agent.teamwatch import TeamWatch
    from bite.bus import RobotState
    from bite.errors import DroppedError

    w = TeamWatch("b", ["a", "b", "c"], bus=None)  # type: ignore[arg-type]  # no membership needed
    w.on_state(RobotState(sender="a", status="running", dropped=[]))
    w.on_state(RobotState(sender="zz", status="running", dropped=["b"]))  # not a teammate: ignored
    assert w.dropped_by is None
    w.on_state(RobotState(sender="c", status="running", dropped=["b"]))
    with pytest.raises(DroppedError, match=r"robot 'b' \(this one\) was dropped by its team: teammate 'c'"):
        await asyncio.wait_for(w.run(), 5)


def test_a_dropped_teammates_commits_are_not_a_split() -> None:
    """What a robot this one dropped committed alone (cut off, say) is not compared with ours."""
    from bite.agent.teamwatch import TeamWatch
    from bite.bus import RobotState

    w = TeamWatch("a", ["a", "b", "c"], bus=None)  # type: ignore[arg-type]  # comparisons only
    w.dropped.add("c")
    w.committed("alloc", "a=lead,b=follow")
    w.on_state(RobotState(sender="c", status="running", recent={"alloc": "a=lead,b=follow,c=follow_2"}))
    w.on_state(RobotState(sender="b", status="running", recent={"alloc": "a=lead,b=follow"}))
    assert w.splits == {}
    w.on_state(RobotState(sender="b", status="running", recent={"other": "x"}))
    w.committed("other", "y")  # b is still compared
    assert w.split_list() == ["other: a=y, b=x"]


def test_commits_go_around_a_ring_and_a_split_is_seen_by_two_neighbours() -> None:
    """Each member's commits go to the next member by id (the last to the first); a member that
    committed otherwise is noticed by the one after it and by itself, from the one before it."""
    from bite.agent.teamwatch import TeamWatch
    from bite.agent.telemetry import next_in_ring
    from bite.bus import Commits

    members = ["a", "b", "c", "d"]
    assert [next_in_ring(r, members) for r in members] == ["b", "c", "d", "a"]
    assert next_in_ring("a", ["a"]) == "" and next_in_ring("z", members) == ""
    results = {"a": "x", "b": "x", "c": "y", "d": "x"}  # c committed otherwise
    watches = {r: TeamWatch(r, members, bus=None) for r in members}  # type: ignore[arg-type]  # comparisons only
    for r, w in watches.items():
        w.committed("i1", results[r])
    for r in members:
        watches[next_in_ring(r, members)].on_commits(Commits(sender=r, commits={"i1": results[r]}))
    assert {r for r, w in watches.items() if w.splits} == {"c", "d"}
    assert watches["d"].split_list() == ["i1: c=y, d=x"]
    watches["b"].on_commits(Commits(sender="zz", commits={"i1": "q"}))  # not a teammate: no say
    assert "zz" not in watches["b"].theirs["i1"]


async def test_a_robots_commits_of_a_moment_go_to_each_ring_neighbour_in_one_message() -> None:
    """Two decisions committed within COMMITS_DELAY go to the next member in one message; a
    decision among other members goes to its own next member; a failed one is not sent."""
    import asyncio

    from bite.agent.telemetry import Telemetry
    from bite.robots import KinematicWorld

    sent: list[tuple[str, dict[str, str]]] = []
    flushed = asyncio.Event()

    class Bus:
        def publish_commits(self, to: str, commits: dict[str, str]) -> None:
            sent.append((to, commits))
            flushed.set()

        def publish_decision(self, record: object) -> None:
            pass

    t = Telemetry("b", Bus(), KinematicWorld().add("b", 0.0, 0.0, 0.0))  # type: ignore[arg-type]
    t._for_ring("i1", "x", ["a", "b", "c"])
    t._for_ring("i2", "y", ["a", "b", "c"])
    t._for_ring("i3", "z", ["a", "b"])  # b is last: its next is a
    t._for_ring("i4", "-", ["b"])  # alone: no one to compare with
    await asyncio.wait_for(flushed.wait(), 5)
    assert sorted(sent) == [("a", {"i3": "z"}), ("c", {"i1": "x", "i2": "y"})]
