"""A robot dropped stays dropped: the ride-through keeps what it learnt, membership keeps it out."""

from __future__ import annotations

import asyncio
import time
from pathlib import Path

import msgspec
import pytest

from bite.agent.teamwatch import TeamWatch
from bite.bus import RobotState
from bite.bus.membership import Membership
from bite.errors import DroppedError
from bite.spec import load_team


class _Bus:
    """The two things a team watch asks a bus (the fast tier; tests/test_faults.py runs real ones)."""

    def __init__(self, robots: set[str]) -> None:
        self.membership = Membership()
        for r in robots:
            self.membership.update(r, True)
        self.cut_off = False

    def alive(self) -> frozenset[str]:
        return self.membership.alive()


class _Joined(asyncio.Event):
    """The watch's "a teammate is back" event, telling the test when the ride-through waits on it."""

    def __init__(self) -> None:
        super().__init__()
        self.waiting = asyncio.Event()

    async def wait(self) -> bool:
        self.waiting.set()
        return await super().wait()


async def test_a_drop_told_during_the_outage_survives_the_ride_through() -> None:
    """A teammate's "dropped" state arriving while this robot rides an outage through stops it after."""
    bus = _Bus({"a", "b", "c"})
    w = TeamWatch("c", ["a", "b", "c"], bus, policy="reallocate")  # type: ignore[arg-type]
    w._joined = joined = _Joined()
    bus.cut_off = True
    w.cut(True)  # the router is lost: the watch rides the outage through
    task = asyncio.create_task(w.run())
    await asyncio.wait_for(joined.waiting.wait(), 5)
    w.on_state(RobotState(sender="a", status="running", dropped=["c"]))  # told during the outage
    bus.cut_off = False
    w.cut(False)  # the router is back, the ride-through ends
    with pytest.raises(DroppedError, match=r"robot 'c' \(this one\) was dropped by its team: teammate 'a'"):
        await asyncio.wait_for(task, 3)


def test_a_teammates_drop_is_taken_up_by_this_robots_own_policy() -> None:
    """A state listing a teammate as dropped makes this robot drop it too (one view for the team)."""
    bus = _Bus({"a", "b", "c"})
    lost: list[str] = []
    w = TeamWatch("a", ["a", "b", "c"], bus, policy="reallocate", on_lost=lost.append)  # type: ignore[arg-type]

    async def take() -> None:
        w.on_state(RobotState(sender="zz", status="running", dropped=["b"]))  # not a teammate: ignored
        w.on_state(RobotState(sender="c", status="running", dropped=["b"]))
        w.on_state(RobotState(sender="c", status="running", dropped=["b"]))  # queued once
        assert w._lost.qsize() == 1
        task = asyncio.create_task(w.run())
        while not w._lost.empty():  # noqa: ASYNC110 -- the watch's own queue, bounded by the timeout below
            await asyncio.sleep(0)
        await asyncio.sleep(0)
        task.cancel()

    asyncio.run(asyncio.wait_for(take(), 5))
    assert lost == ["b"] and w.dropped == {"b"}
    assert "b" not in bus.alive() and bus.membership.is_out("b")


async def test_a_dropped_robot_stays_out_when_its_token_returns(router: tuple[str, ...]) -> None:
    """Real zenoh: once a's watch dropped b, b's returning token never counts it alive again, its
    messages are ignored, and a tells it (its state) that it was dropped."""
    from bite.bus import Bus, BusConfig, BusEvents, Inform

    from aibo_helpers import until

    cfg = BusConfig(connect=router)
    lost: list[str] = []
    rejoined: list[str] = []
    heard: list[Inform] = []
    async with Bus("m", "a", cfg, events=BusEvents(inform=lambda team, m: heard.append(m))) as a:
        w = TeamWatch("a", ["a", "b"], a, policy="reallocate", on_lost=lost.append, on_rejoin=rejoined.append)
        a.membership.subscribe(w.on_member)
        b = Bus("m", "b", cfg)
        await b.start()
        assert await a.membership.wait_for({"b"}, 5) == frozenset()
        watching = asyncio.create_task(w.run())
        try:
            await b.close()  # b is lost: after the grace a drops it
            await until(lambda: lost == ["b"], within=5)
            async with Bus("m", "b", cfg) as b2:  # b's token is back (a robot resumed after a long stop)
                await until(lambda: rejoined == ["b"], within=5)
                assert "b" not in a.alive() and await a.membership.wait_for({"b"}, 0.3) == {"b"}
                b2.inform("team", Inform(sender="b", facts={"progress": 1}, behavior="x", reason="until"))
                await until(lambda: a.counters.from_dropped >= 1, within=5)
        finally:
            watching.cancel()
    assert heard == [] and w.dropped == {"b"}


LONE = """\
mission: lone
robots: [{id: a}]
start: s
behaviors:
  s: {team: true, taskwork: "lone_tasks:Done", next: [x, y], decide: SF1}
  x: {taskwork: "lone_tasks:Done"}
  y: {taskwork: "lone_tasks:Done"}
"""


async def test_a_split_seen_just_after_the_mission_ended_fails_the_robot(
    tmp_path: Path, router: tuple[str, ...]
) -> None:
    """A teammate's state showing a split that arrives while the agent shuts down still fails it."""
    from bite.agent.assembly import open_agent
    from bite.team.runner import team_config

    (tmp_path / "lone.yaml").write_text(LONE)
    (tmp_path / "lone_tasks.py").write_text(
        "from bite import Taskwork\n\n\nclass Done(Taskwork):\n    async def run(self):\n        return\n"
    )
    team = load_team(tmp_path / "lone.yaml")
    cfg = team_config(team, driver={"kind": "kinematic"}, speed=10, bus={"connect": list(router)})
    async with open_agent(cfg, team) as agent:
        close = agent.driver.close

        async def close_and_hear() -> None:  # the split arrives right after mission_done
            agent.watch.on_state(RobotState(sender="z", status="running", recent={"s~decide~1": "y"}))
            await close()

        agent.driver.close = close_and_hear  # type: ignore[method-assign]
        report = await asyncio.wait_for(agent.run(), 30)
    assert report.status == "failed" and "s~decide~1: a=x, z=y" in report.error, report


def test_the_checker_flags_a_dropped_robot_that_ended_done() -> None:
    """bite chaos: a robot a teammate's final state lists as dropped must not end done."""
    from bite.chaos import History, check
    from bite.chaos.history import AgentEnd

    from conftest import FORMATION

    team = load_team(FORMATION)
    h = History("partition", 2, ["a", "b", "c"])
    for r in "abc":
        h.ends.append(AgentEnd(robot=r, process=r, exit_code=0, status="done"))
    h.finals = {r: RobotState(sender=r, status="done", dropped=["c"] if r != "c" else []) for r in "abc"}
    found = [v.detail for v in check(h, team, 2.0) if v.invariant == "termination"]
    assert found == ["c ended done though a, b dropped it"]
    h.ends[2] = AgentEnd(robot="c", process="c", exit_code=1, status="failed", error="robot 'c' (this one) was dropped")
    assert check(h, team, 2.0) == []


@pytest.mark.slow
async def test_a_robot_cut_off_past_the_lease_stops_naming_itself_and_the_rest_finish(tmp_path: Path) -> None:
    """Processes through link proxies: c's link blackholed for 3 leases; a and b drop it and finish,
    c learns it was dropped once back (not during its ride-through only) and stops; the run is clean."""
    from bite.chaos import run_once
    from bite.chaos.nemesis import FaultPlan
    from bite.team.runner import team_config

    from conftest import FORMATION

    team = load_team(FORMATION)
    template = team_config(team, driver={"kind": "kinematic"}, speed=5, log_level="warning")
    p = FaultPlan("partition", 0, 1.5, 6.0, ("c",))
    r = await run_once(team, template, p, tmp_path / "run", cap_s=60)
    ends = {e.split(":")[0]: e.split(":")[1] for e in r.outcome.split()}
    assert ends == {"a": "done(0)", "b": "done(0)", "c": "failed(1)"}, r.outcome
    errors = (tmp_path / "run" / "c.report.json").read_text()
    assert "robot 'c' (this one) was dropped by its team" in errors
    assert r.violations == []


PAIR = """\
mission: pair
robots: [{id: a}, {id: b}]
start: s
behaviors:
  s: {team: true, taskwork: "lone_tasks:Done", next: [x, y], decide: SF1}
  x: {taskwork: "lone_tasks:Done"}
  y: {taskwork: "lone_tasks:Done"}
"""


async def test_teammates_that_run_different_specs_refuse_each_other_at_join(
    tmp_path: Path, router: tuple[str, ...]
) -> None:
    """Real zenoh: b's spec has one behavior more; both agents refuse at join, naming both robots
    and what differs, before any decision."""
    from bite.agent.assembly import open_agent
    from bite.errors import SpecMismatchError
    from bite.team.runner import team_config

    (tmp_path / "lone_tasks.py").write_text(
        "from bite import Taskwork\n\n\nclass Done(Taskwork):\n    async def run(self):\n        return\n"
    )
    (tmp_path / "a.yaml").write_text(PAIR)
    (tmp_path / "b.yaml").write_text(PAIR + '  z: {taskwork: "lone_tasks:Done"}\n')
    errors: dict[str, str] = {}

    async def run(robot: str) -> None:
        team = load_team(tmp_path / f"{robot}.yaml")
        template = team_config(team, driver={"kind": "kinematic"}, speed=10, bus={"connect": list(router)})
        cfg = msgspec.structs.replace(template, robot=robot)
        async with open_agent(cfg, team) as agent:
            with pytest.raises(SpecMismatchError) as exc:
                await agent.run()
            errors[robot] = str(exc.value)
            assert agent.telemetry.commits == {}  # refused before the mission

    async with asyncio.timeout(30):
        await asyncio.gather(run("a"), run("b"))
    assert errors["a"].startswith(
        "robot 'a' (this one) and robot 'b' run different specs or configurations: behaviors ("
    )
    assert errors["b"].startswith("robot 'b' (this one) and robot 'a' run different specs")
    assert "settings" not in errors["a"] and "robots" not in errors["a"]


async def test_teammates_that_run_the_same_spec_agree_at_join(tmp_path: Path, router: tuple[str, ...]) -> None:
    """The same spec, its mappings in another order: the fingerprints agree and the mission runs."""
    from bite.agent.assembly import open_agent
    from bite.team.runner import team_config

    (tmp_path / "lone_tasks.py").write_text(
        "from bite import Taskwork\n\n\nclass Done(Taskwork):\n    async def run(self):\n        return\n"
    )
    (tmp_path / "a.yaml").write_text(PAIR)
    (tmp_path / "b.yaml").write_text(
        PAIR.replace(
            '  x: {taskwork: "lone_tasks:Done"}\n  y: {taskwork: "lone_tasks:Done"}\n',
            '  y: {taskwork: "lone_tasks:Done"}\n  x: {taskwork: "lone_tasks:Done"}\n',
        )
    )
    statuses: dict[str, str] = {}

    async def run(robot: str) -> None:
        team = load_team(tmp_path / f"{robot}.yaml")
        template = team_config(team, driver={"kind": "kinematic"}, speed=10, bus={"connect": list(router)})
        cfg = msgspec.structs.replace(template, robot=robot)
        async with open_agent(cfg, team) as agent:
            statuses[robot] = (await agent.run()).status

    async with asyncio.timeout(30):
        await asyncio.gather(run("a"), run("b"))
    assert statuses == {"a": "done", "b": "done"}


@pytest.mark.slow
async def test_an_agent_process_given_one_behavior_more_is_refused_by_its_team(tmp_path: Path) -> None:
    """Three bite-agent processes, c's spec with one extra behavior: every one exits 2 at join, and
    c's report names c, a teammate and the behaviors."""
    import json
    import shutil

    from test_team import start_agent, start_router, stop

    from conftest import FORMATION

    for sub in ("same", "odd"):
        (tmp_path / sub).mkdir()
        for f in ("formation.yaml", "formation_tasks.py"):
            shutil.copy(FORMATION.parent / f, tmp_path / sub / f)
    odd = tmp_path / "odd" / "formation.yaml"
    odd.write_text(
        odd.read_text().replace("behaviors:\n", "behaviors:\n  idle: {taskwork: formation_tasks:GetReady}\n", 1)
    )
    router, endpoint = await start_router()
    try:
        agents = {
            r: await start_agent(
                tmp_path / ("odd" if r == "c" else "same") / "formation.yaml", r, endpoint, tmp_path / f"{r}.json"
            )
            for r in "abc"
        }
        async with asyncio.timeout(60):
            codes = {r: await p.wait() for r, p in agents.items()}
    finally:
        for p in agents.values():
            await stop(p)
        await stop(router)
    assert codes == {"a": 2, "b": 2, "c": 2}
    errors = {r: json.loads((tmp_path / f"{r}.json").read_text())["error"] for r in "abc"}
    assert errors["c"].startswith("robot 'c' (this one) and robot ") and "behaviors (" in errors["c"], errors
    assert "robot 'c' run different specs" in errors["a"] and "robot 'c' run different specs" in errors["b"], errors


async def test_a_team_that_waits_on_a_lost_robot_says_so_within_the_stall_timeout() -> None:
    """Under continue: a is lost while it leads; b and c stand still behind it; once stall_timeout
    passes with nobody moving, the mission fails naming a, lead_c and line_walk."""
    import time

    from bite.errors import PeerLostError

    bus = _Bus({"a", "b", "c"})
    here = ["column", "line_walk", "follow_1"]
    w = TeamWatch(
        "b", ["a", "b", "c"], bus, policy="continue", stall=10.0, stack=lambda: here, pose=lambda: (900.0, 0.0)
    )  # type: ignore[arg-type]
    w.on_state(RobotState(sender="a", status="running", stack=["column", "line_walk", "lead_c"], pose=[1500, 0, 0]))
    w.on_state(RobotState(sender="c", status="running", stack=["column", "line_walk", "follow_2"], pose=[300, 0, 0]))
    bus.membership.update("a", False)
    w.on_member("a", False)
    task = asyncio.create_task(w.run())
    async with asyncio.timeout(5):  # the watch's grace is 0.5 s; it exposes no event for a drop
        while "a" not in w.dropped:  # noqa: ASYNC110
            await asyncio.sleep(0.05)
    t = time.monotonic()
    w._judge_stall(t + 1)  # the team as it stands
    w.on_state(RobotState(sender="c", status="running", stack=["column", "line_walk", "follow_2"], pose=[400, 0, 0]))
    w._judge_stall(t + 9)  # c moved 100 mm: progress, the wait starts again
    w._judge_stall(t + 18)
    assert w.stalled is None and not task.done()
    w._judge_stall(t + 19.5)  # 10.5 s without progress
    with pytest.raises(
        PeerLostError, match=r"cannot go on without robot 'a': it was lost while it ran lead_c under line_walk"
    ):
        await asyncio.wait_for(task, 3)


def test_a_lost_robot_whose_part_the_team_has_left_is_not_waited_on() -> None:
    """Once this robot's stack no longer holds the behavior the lost robot had a part in, nothing is judged."""
    bus = _Bus({"a", "b"})
    here = ["column", "line_walk", "follow_1"]
    w = TeamWatch("b", ["a", "b"], bus, policy="continue", stall=10.0, stack=lambda: here)  # type: ignore[arg-type]
    w.on_state(RobotState(sender="a", status="running", stack=["column", "line_walk", "lead_c"], pose=[0, 0, 0]))
    w._drop("a")
    assert w._waited_on() == {"a": ("line_walk", "lead_c")}
    here = ["done_phase"]
    assert w._waited_on() == {} and w._held == {}


@pytest.mark.slow
async def test_under_continue_followers_of_a_killed_leader_end_within_the_stall_timeout(tmp_path: Path) -> None:
    """Processes: on_member_lost: continue, the column's leader is killed; b and c, which followed
    it, fail within stall_timeout (3 s here) naming a and lead_c, not at mission_timeout (600 s)."""
    import json
    import shutil

    from test_team import start_agent, start_router, stop

    from bite.bus import Bus, BusConfig, BusEvents

    from conftest import FORMATION

    for f in ("formation.yaml", "formation_tasks.py"):
        shutil.copy(FORMATION.parent / f, tmp_path / f)
    spec = tmp_path / "formation.yaml"
    spec.write_text(
        spec.read_text().replace("settings:\n", "settings:\n  on_member_lost: continue\n  stall_timeout: 3\n", 1)
    )
    router, endpoint = await start_router()
    leading = asyncio.Event()
    events = BusEvents(state=lambda s: leading.set() if s.sender == "a" and "lead_c" in s.stack else None)
    monitor = Bus("formation", "monitor", BusConfig(connect=(endpoint,)), events=events)
    await monitor.start(monitor_states=True, token=False)
    agents = {r: await start_agent(spec, r, endpoint, tmp_path / f"{r}.json") for r in "abc"}
    try:
        async with asyncio.timeout(60):
            await leading.wait()
            agents["a"].kill()
            codes = {r: await agents[r].wait() for r in "bc"}
    finally:
        for p in agents.values():
            await stop(p)
        await monitor.close()
        await stop(router)
    errors = {r: json.loads((tmp_path / f"{r}.json").read_text())["error"] for r in "bc"}
    assert codes == {"b": 1, "c": 1}, errors
    for r in "bc":
        assert "the team cannot go on without robot 'a': it was lost while it ran lead_c under line_walk" in errors[r]


def test_a_robot_this_one_dropped_has_no_say_in_who_is_dropped() -> None:
    """A state from a teammate this robot dropped, listing this robot (or another) as dropped, changes nothing."""
    bus = _Bus({"a", "b", "c"})
    w = TeamWatch("a", ["a", "b", "c"], bus, policy="continue")  # type: ignore[arg-type]
    w._drop("c")
    w.on_state(RobotState(sender="c", status="running", dropped=["a", "b"]))
    assert w.dropped_by is None and w._lost.empty() and w.dropped == {"c"}


async def test_a_stalled_loop_is_not_taken_for_a_stop_when_teammates_that_ended_leave() -> None:
    """Right after this robot's clock jumped past the lease, a teammate that said it ended (its
    ``end`` mark) and then vanished is no sign it was dropped; one that vanished without is."""
    bus = _Bus({"a", "b", "c"})
    w = TeamWatch("c", ["a", "b", "c"], bus, policy="reallocate", lease=2.0)  # type: ignore[arg-type]
    w.stopped_s, w._stopped_at = 3.0, time.monotonic()  # as clock() notes a 3 s jump
    w.on_mark("a", "end", "done")
    w.vanished("a")  # a finished and left while c's loop stalled
    assert w._lost.empty()
    w.vanished("b")  # b vanished without ending: with the jump, c was dropped
    task = asyncio.create_task(w.run())
    with pytest.raises(DroppedError, match=r"robot 'c' \(this one\) was dropped by its team: its process was stopped"):
        await asyncio.wait_for(task, 3)
