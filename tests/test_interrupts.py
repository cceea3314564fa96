"""Interrupts (emergencies) on team behaviors: the spec, the check, and the kernel's preemption."""

from __future__ import annotations

import asyncio
from collections.abc import Callable
from pathlib import Path

import msgspec
import pytest

from bite.errors import InterruptAbort, SpecError
from bite.interactions import Library
from bite.kernel import Alarm, BehaviorGraph, Control, Interrupt, Observer, parse_condition
from bite.kernel.interaction import DecideResult, Interaction, Step
from bite.spec import load_team
from bite.team.display import summary
from bite.team.outputs import report_json

from kernel_helpers import B, Facts, Recorder, controls, forever
from memory import MemoryNet

PATROL = """
mission: patrol
robots: [{id: a}, {id: b}, {id: c}]
facts:
  intruder: {type: number, merge: local}
  clear: {type: number}
start: patrol
behaviors:
  patrol:
    team: true
    children: [beat_a, beat_b, beat_c]
    next: [home]
    interrupts:
      - {when: "intruder > 0", do: regroup, resume: next}
  beat_a: {}
  beat_b: {}
  beat_c: {}
  regroup: {team: true, until: "clear > 0"}
  home: {team: true}
"""

Write = Callable[[str], Path]


def problems(write: Write, text: str) -> list[str]:
    with pytest.raises(SpecError) as info:
        load_team(write(text))
    return [f"{p.path}: {p.message}" for p in info.value.problems]


def test_an_interrupt_compiles_onto_its_behavior(write_spec: Write) -> None:
    """`interrupts` on a team behavior reaches the kernel's graph: condition, handler, resume."""
    team = load_team(write_spec(PATROL))
    (it,) = team.graph["patrol"].interrupts
    assert (sorted(it.when.names), it.do, it.resume) == (["intruder"], "regroup", "next")
    assert team.graph["beat_a"].interrupts == ()


@pytest.mark.parametrize(
    ("edit", "expected"),
    [
        (("patrol:\n    team: true\n", "patrol:\n"), "interrupts preempt a team behavior"),
        (("do: regroup", "do: regrup"), "unknown behavior 'regrup' (did you mean 'regroup'?)"),
        (("do: regroup", "do: beat_a"), "'beat_a' is under the interrupted behavior"),
        (("do: regroup", "do: patrol"), "'patrol' is the interrupted behavior"),
        (("regroup: {team: true,", "regroup: {"), "'regroup' is not a team behavior"),
        (("regroup: {team: true,", "regroup: {team: true, next: [home],"), "resume: next says what follows it"),
        (('"intruder > 0"', '"intruders > 0"'), "unknown fact 'intruders'"),
        (('"intruder > 0"', '"intruder >> 0"'), "condition does not parse"),
        (("resume: next", "resume: later"), "interrupts[0].resume"),
    ],
)
def test_bite_check_refuses_a_bad_interrupt(write_spec: Write, edit: tuple[str, str], expected: str) -> None:
    """Each mistake in an interrupt is refused with its path: not on a team behavior, an unknown
    or wrong handler (itself, under it, not a team behavior, with next), a bad condition or resume."""
    old, new = edit
    assert old in PATROL
    found = problems(write_spec, PATROL.replace(old, new, 1))
    assert any(p.startswith("behaviors.patrol.interrupts") and expected in p for p in found), found


# -- the kernel: preemption, in one process over the in-memory net (the fast tier) ---------------


class MemoryAlarms:
    """A stand-in for the bus's alarm link: an alarm (and each member's ack, which carries it)
    reaches every other control one loop turn later, and each switch is recorded."""

    def __init__(self, me: str, net: dict[str, Control]) -> None:
        self.me = me
        self.net = net
        self.sent: list[Alarm] = []
        self.switches: list[tuple[str, str, str]] = []  # (robot, behavior, cause)

    def raise_alarm(self, alarm: Alarm, subteam: str, members: frozenset[str]) -> None:
        self.sent.append(alarm)
        loop = asyncio.get_running_loop()
        for robot in sorted(members - {self.me}):
            loop.call_soon(self.net[robot].alarm, alarm)

    def switched(self, alarm: Alarm, subteam: str, at: float) -> None:
        self.switches.append((self.me, alarm.behavior, alarm.cause))
        if alarm.cause != self.me:  # the ack carries the alarm to everyone, as the bus's does
            loop = asyncio.get_running_loop()
            for robot in sorted(set(self.net) - {self.me}):
                loop.call_soon(self.net[robot].alarm, alarm)


def patrol_graph(resume: str = "next", handler_script: bool = False) -> BehaviorGraph:
    it = Interrupt(parse_condition("intruder > 0"), "regroup", resume)  # type: ignore[arg-type]
    return BehaviorGraph(
        [
            B("patrol", team=True, children=["beat_a", "beat_b", "beat_c"], next=["home"], interrupts=(it,)),
            B("beat_a"),
            B("beat_b"),
            B("beat_c"),
            B("regroup", team=True),
            B("home", team=True),
        ],
        "patrol",
    )


def team_of(
    graph: BehaviorGraph, rec: Recorder, values: dict[str, int] | None = None, **kw: object
) -> tuple[list[Control], dict[str, Facts], dict[str, MemoryAlarms]]:
    """Three controls a, b, c over one in-memory net, each with its own facts and alarm link."""
    robots = ["a", "b", "c"]
    facts = {r: Facts(graph, **(values or {"intruder": 0})) for r in robots}
    net: dict[str, Control] = {}
    links = {r: MemoryAlarms(r, net) for r in robots}
    cs = []
    mem = MemoryNet(robots)
    for r in robots:
        f = facts[r]
        (c,) = controls(graph, [r], rec, mem, team=robots, conditions=f, inbox=f.inbox, alarms=links[r], **kw)
        net[r] = c
        cs.append(c)
    return cs, facts, links


async def test_one_member_that_sees_the_emergency_switches_its_whole_subteam() -> None:
    """b alone sees the intruder: b leaves patrol at once and alarms; a and c switch on receipt;
    all three run the handler, then patrol's successor (resume: next), none its beat again."""
    rec = Recorder({"beat_a": forever, "beat_b": forever, "beat_c": forever})
    cs, facts, links = team_of(patrol_graph(), rec)
    runs = [asyncio.create_task(c.run()) for c in cs]
    for r, beat in (("a", "beat_a"), ("b", "beat_b"), ("c", "beat_c")):
        await rec.started(r, beat)
    await facts["b"].set(intruder=1)
    async with asyncio.timeout(5):
        await asyncio.gather(*runs)
    assert {r: rec.ran(r) for r in "abc"} == {
        "a": ["beat_a", "regroup", "home"],
        "b": ["beat_b", "regroup", "home"],
        "c": ["beat_c", "regroup", "home"],
    }
    assert [(a.behavior, a.cause, a.epoch) for a in links["b"].sent] == [("patrol", "b", 1)]
    assert not links["a"].sent and not links["c"].sent  # one alarm, from the one that knew
    assert sorted(s for lk in links.values() for s in lk.switches) == [(r, "patrol", "b") for r in "abc"]
    assert [e for r, e, b in rec.events if b.startswith("beat")].count("stop") == 3  # each beat was stopped


async def test_resume_restart_enters_the_behavior_again_and_abort_fails_naming_the_cause() -> None:
    """restart: after the handler, patrol runs again (allocated anew, its second entry); abort:
    the run raises InterruptAbort naming the behavior, the handler and who detected it."""

    async def beat(frame, rec: Recorder) -> None:  # type: ignore[no-untyped-def]
        if [b for _, e, b in rec.events if e == "run"].count(frame.name) < 2:  # the first entry runs until preempted
            await asyncio.Event().wait()

    async def regroup(frame, rec: Recorder) -> None:  # type: ignore[no-untyped-def]
        for f in facts.values():
            f.values["intruder"] = 0  # the emergency is over

    rec = Recorder({"beat_a": beat, "beat_b": beat, "beat_c": beat, "regroup": regroup})
    cs, facts, _ = team_of(patrol_graph("restart"), rec)
    runs = [asyncio.create_task(c.run()) for c in cs]
    await rec.started("c", "beat_c")
    await rec.started("a", "beat_a")
    await facts["c"].set(intruder=1)
    async with asyncio.timeout(5):
        await asyncio.gather(*runs)
    assert rec.ran("a") == ["beat_a", "regroup", "beat_a", "home"]
    assert cs[0]._entries[("patrol",)] == 2

    rec = Recorder({"beat_a": forever, "beat_b": forever, "beat_c": forever})
    cs, facts, _ = team_of(patrol_graph("abort"), rec)
    runs = [asyncio.create_task(c.run()) for c in cs]
    await rec.started("a", "beat_a")
    await facts["a"].set(intruder=1)
    async with asyncio.timeout(5):
        done = await asyncio.gather(*runs, return_exceptions=True)
    assert all(isinstance(e, InterruptAbort) for e in done), done
    assert "interrupt of 'patrol' detected by a: ran 'regroup', then resume: abort" in str(done[1])


class _Hangs(Step):
    """A protocol step that waits for ever (only a cancellation ends it)."""

    async def run(self) -> None:
        await asyncio.Event().wait()


async def test_an_interaction_in_flight_is_cancelled_without_committing() -> None:
    """A decision under way under the interrupted behavior is cancelled at once (no result, no
    fallback, long before its timeout), and the handler runs instead."""
    hangs = Interaction(
        "hangs",
        "decide",
        BehaviorGraph([B("wait")], "wait"),
        {"wait": _Hangs},
        talks=False,
        timeout=60.0,
        fallback=lambda ctx: DecideResult(ctx.candidates[0]),
    )
    it = Interrupt(parse_condition("intruder > 0"), "regroup", "next")
    g = BehaviorGraph(
        [
            B("patrol", team=True, children=["sweep"], next=["home"], interrupts=(it,)),
            B("sweep", team=True, next=["x", "y"], points={"decide": "hangs"}),
            B("x"),
            B("y"),
            B("regroup", team=True),
            B("home", team=True),
        ],
        "patrol",
    )
    outcomes: list[str] = []

    class Outcomes(Observer):
        nested = False

        def interaction_ended(self, run, ctx, seconds, outcome) -> None:  # type: ignore[no-untyped-def]
            outcomes.append(outcome)

    lib = Library()
    rec = Recorder()
    cs, facts, _ = team_of(g, rec, observer=Outcomes())
    for c in cs:
        c.resolve = lambda name: hangs if name == "hangs" else lib(name)
    runs = [asyncio.create_task(c.run()) for c in cs]
    await rec.started("a", "sweep")
    for f in facts.values():  # every member is in the decision
        await f.deciding_seen.wait()
    await facts["a"].set(intruder=1)
    async with asyncio.timeout(5):
        await asyncio.gather(*runs)
    assert outcomes == ["failed: cancelled"] * 3
    assert {tuple(rec.ran(r)) for r in "abc"} == {("sweep", "regroup", "home")}


async def test_when_two_interrupts_fire_at_once_the_outer_one_wins_on_every_member() -> None:
    """a sees the inner emergency as b sees the outer one: whatever order the alarms arrive in,
    every member ends in the outer handler, and the inner handler is left or never entered."""
    outer = Interrupt(parse_condition("fire > 0"), "evacuate", "next")
    inner = Interrupt(parse_condition("intruder > 0"), "regroup", "next")
    g = BehaviorGraph(
        [
            B("mission", team=True, children=["patrol"], next=["debrief"], interrupts=(outer,)),
            B("patrol", team=True, children=["beat_a", "beat_b", "beat_c"], interrupts=(inner,)),
            B("beat_a"),
            B("beat_b"),
            B("beat_c"),
            B("regroup", team=True),
            B("evacuate", team=True),
            B("debrief", team=True),
        ],
        "mission",
    )

    async def hold(frame, rec: Recorder) -> None:  # type: ignore[no-untyped-def]
        await asyncio.Event().wait()  # a handler that only an outer interrupt ends

    rec = Recorder({"beat_a": forever, "beat_b": forever, "beat_c": forever, "regroup": hold})
    robots = ["a", "b", "c"]
    cs, facts, _ = team_of(g, rec, {"intruder": 0, "fire": 0})
    runs = [asyncio.create_task(c.run()) for c in cs]
    for r in robots:
        await rec.started(r, f"beat_{r}")
    await asyncio.gather(facts["a"].set(intruder=1), facts["b"].set(fire=1))
    async with asyncio.timeout(5):
        await asyncio.gather(*runs)
    for r in robots:
        ran = rec.ran(r)
        assert ran[-2:] == ["evacuate", "debrief"], (r, ran)
        assert "regroup" not in ran[ran.index("evacuate") :]


# -- the whole path on real Zenoh: one process per robot -----------------------------------------

PATROL_TASKS = '''
"""Patrol taskwork: each beat walks its round; the one with spot_after sees an intruder then."""

from bite import Taskwork


class Beat(Taskwork):
    async def run(self) -> None:
        spot = float(self.ctx.params.get("spot_after", 0))
        if spot:
            await self.ctx.clock.sleep(spot)
            self.ctx.set_fact("intruder", 1)  # this robot's own perception (merge: local)
        await self.ctx.clock.sleep(float(self.ctx.params["seconds"]))


class Quick(Taskwork):
    async def run(self) -> None:
        await self.ctx.clock.sleep(0.05)
'''

PATROL_RUN = """
mission: patrol-e2e
robots: [{id: a}, {id: b}, {id: c}]
facts:
  intruder: {type: number, merge: local}
start: patrol
behaviors:
  patrol:
    team: true
    children: [beat_a, beat_b, beat_c]
    next: [home]
    interrupts:
      - {when: "intruder > 0", do: regroup, resume: next}
  beat_a: {taskwork: "patrol_tasks:Beat", params: {seconds: 60}}
  beat_b: {taskwork: "patrol_tasks:Beat", params: {seconds: 60, spot_after: 1.0}}
  beat_c: {taskwork: "patrol_tasks:Beat", params: {seconds: 60}}
  regroup: {team: true, taskwork: "patrol_tasks:Quick"}
  home: {team: true, taskwork: "patrol_tasks:Quick"}
settings: {mission_timeout: 40}
"""


@pytest.mark.slow
async def test_three_robots_in_three_processes_switch_on_one_alarm_over_zenoh(tmp_path: Path) -> None:
    """Robot b alone sees the intruder (a local fact): b's alarm over a real router switches a
    and c out of their 60 s beats; every robot records one preemption of patrol by b, switched
    after b detected it, and the mission ends done without waiting for the beats."""
    from bite.team.runner import run_team, team_config

    (tmp_path / "patrol_tasks.py").write_text(PATROL_TASKS)
    spec = tmp_path / "patrol.yaml"
    spec.write_text(PATROL_RUN)
    team = load_team(spec)
    async with asyncio.timeout(90):
        report = await run_team(team, team_config(team, driver={"kind": "kinematic"}), processes=True)
    assert report.ok, [(r.robot, r.error) for r in report.reports]
    seen = {r.robot: r.stats.preemptions for r in report.reports}
    for robot, (p,) in seen.items():
        assert (p.behavior, p.handler, p.cause_robot) == ("patrol", "regroup", "b"), robot
        assert p.switched_at >= p.detected_at
    assert {p.detected_at for (p,) in seen.values()} == {seen["b"][0].detected_at}  # one detection, told to all
    assert all(not r.stats.unacked for r in report.reports)  # a and c acknowledged in time
    assert all(r.stats.by_kind.get("alarm", 0) == (r.robot == "b") for r in report.reports)
    assert sorted(r.robot for r in report.reports if r.stats.by_kind.get("alarm_ack")) == ["a", "c"]
    assert max(r.stats.task_s for r in report.reports) < 60  # not one beat ran its course
    (line,) = [x for x in summary(report).splitlines() if x.startswith("interrupt ")]
    assert "patrol -> regroup, seen by b: 3 member(s) switched within" in line
    robots = report_json(report)["robots"]
    assert isinstance(robots, list) and [len(r["preemptions"]) for r in robots] == [1, 1, 1]
    assert set(robots[0]["preemptions"][0]) >= {"behavior", "handler", "cause_robot", "detected_at", "switched_at"}


@pytest.mark.slow
async def test_the_subteam_switches_when_the_detector_dies_right_after_its_alarm(tmp_path: Path) -> None:
    """b sees the intruder and alarms; its process is SIGKILLed the moment the alarm is seen on
    the router: a and c still switch on it, run the handler and the rest of the mission without b."""
    import os
    import signal

    from bite.agent.config import read_report
    from bite.bus import AlarmAck, AlarmMessage, BusConfig, Router, Tap
    from bite.team.runner import agent_command, team_config

    (tmp_path / "patrol_tasks.py").write_text(PATROL_TASKS)
    spec = tmp_path / "patrol.yaml"
    spec.write_text(PATROL_RUN)
    team = load_team(spec)
    template = team_config(team, driver={"kind": "kinematic"})
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    async with Router() as router, Tap(team.spec.mission, BusConfig(connect=router.endpoints)) as tap:
        procs = {}
        for r in team.robots:
            bus = msgspec.structs.replace(template.bus, connect=router.endpoints)
            cfg = msgspec.structs.replace(template, robot=r, bus=bus)
            cmd = agent_command(cfg, tmp_path / f"{r}.json")
            procs[r] = await asyncio.create_subprocess_exec(*cmd, env=env, start_new_session=True)
        try:
            async with asyncio.timeout(60):
                async for ev in tap.events():
                    if isinstance(ev.message, AlarmMessage) and not isinstance(ev.message, AlarmAck):
                        os.kill(procs["b"].pid, signal.SIGKILL)  # right after its alarm left it
                        break
                codes = {r: await p.wait() for r, p in procs.items()}
        finally:
            for p in procs.values():
                if p.returncode is None:
                    p.kill()
                    await p.wait()
    by = {r: read_report(tmp_path / f"{r}.json", r, codes[r]) for r in team.robots}
    assert codes["b"] == -signal.SIGKILL
    for robot in ("a", "c"):
        r = by[robot]
        assert r.status == "done", (robot, r.error)
        assert [(p.behavior, p.cause_robot) for p in r.stats.preemptions] == [("patrol", "b")]


@pytest.mark.slow
async def test_bite_inspect_shows_the_interrupt_with_every_acknowledgement(tmp_path: Path) -> None:
    """A recorded patrol (in-process team, real Zenoh) shows its interrupt in the inspection: the
    behavior, its entry, the handler, who saw it, and an ack from each other member."""
    from bite.record import inspect_recording
    from bite.record.inspection import format_inspection
    from bite.record.live import record_team
    from bite.team.runner import team_config

    (tmp_path / "patrol_tasks.py").write_text(PATROL_TASKS)
    spec = tmp_path / "patrol.yaml"
    spec.write_text(PATROL_RUN)
    team = load_team(spec)
    async with asyncio.timeout(90):
        report, _ = await record_team(
            team, tmp_path / "p.mcap", template=team_config(team, driver={"kind": "kinematic"})
        )
    assert report.ok
    ins = inspect_recording(tmp_path / "p.mcap")
    (i,) = ins.interrupts
    assert (i.behavior, i.epoch, i.handler, i.cause, sorted(i.acks)) == ("patrol", 1, "regroup", "b", ["a", "c"])
    assert i.alarm_at is not None and all(t >= i.alarm_at for t in i.acks.values())
    assert "patrol (entry 1) -> regroup, seen by b; acks: a +" in format_inspection(ins)


@pytest.mark.slow
async def test_the_formation_emergency_halts_regroups_and_goes_on() -> None:
    """The formation example's emergency spec: the robot in the right-hand slot sees the obstacle,
    the whole team switches to regroup on its one alarm, then walks the rest of the course."""
    from bite.team.runner import run_team, team_config

    from conftest import ROOT

    team = load_team(ROOT / "examples" / "formation" / "formation_emergency.yaml")
    async with asyncio.timeout(90):
        report = await run_team(team, team_config(team, driver={"kind": "kinematic"}, speed=20))
    assert report.ok, [(r.robot, r.error) for r in report.reports]
    preempted = {r.robot: [(p.behavior, p.handler) for p in r.stats.preemptions] for r in report.reports}
    assert preempted == {r: [("triangle", "regroup")] for r in team.robots}
    (cause,) = {p.cause_robot for r in report.reports for p in r.stats.preemptions}
    assert cause in team.robots and report.kinds()["alarm"] == 1
    assert all(report.distance(r) > 5500 for r in team.robots)  # it went on to the end of the 6 m course


# -- subteams bound by the organization ------------------------------------------------------------

BOUND = """
mission: bound
robots: [{id: a}, {id: b}, {id: c}, {id: d}]
subteams: {scouts: [a, b], guards: [c, d]}
start: duty
behaviors:
  duty:
    team: true
    children: [scout, guard]
    allocate: S2
  scout: {team: true, subteam: scouts}
  guard: {team: true, subteam: guards}
"""


def test_bite_check_refuses_unknown_misplaced_and_overlapping_bindings(write_spec: Write) -> None:
    """A binding names a declared subteam, sits on a child among several, and no robot is in two
    bound siblings' subteams; bite graph (and so the monitor's graph) draws it."""
    team = load_team(write_spec(BOUND))
    assert team.graph["scout"].subteam == "scouts"
    from bite.graphview import graph_svg

    assert "run by subteam scouts" in graph_svg(team) and "run by subteam guards" in graph_svg(
        team
    )  # bite graph, the monitor
    found = problems(write_spec, BOUND.replace("subteam: guards", "subteam: gaurds"))
    assert any("unknown subteam 'gaurds' (did you mean 'guards'?)" in p for p in found), found
    found = problems(write_spec, BOUND.replace("guards: [c, d]", "guards: [b, c, d]"))
    assert any("robot 'b' is in the subteams of 'scout' and 'guard'" in p for p in found), found
    found = problems(
        write_spec, BOUND.replace("    children: [scout, guard]", "    subteam: scouts\n    children: [scout, guard]")
    )
    assert any(p.startswith("behaviors.duty.subteam") and "only a child among several" in p for p in found), found


async def test_a_bound_child_is_run_by_its_subteam_with_no_allocation_protocol() -> None:
    """Children bound to subteams go to their subteams' members: the allocate point's protocol
    (S2, which talks) never runs, and every robot gets the child its subteam is bound to."""
    g = BehaviorGraph(
        [
            B("duty", team=True, children=["scout", "guard"], points={"allocate": "S2"}),
            B("scout", team=True, subteam="scouts"),
            B("guard", team=True, subteam="guards"),
        ],
        "duty",
    )
    robots = ["a", "b", "c", "d"]
    rec = Recorder()
    outcomes: list[str] = []

    class Outcomes(Observer):
        def interaction_ended(self, run, ctx, seconds, outcome) -> None:  # type: ignore[no-untyped-def]
            outcomes.append(ctx.protocol)

    from bite.kernel import TeamHierarchy

    net = MemoryNet(robots)
    lib = Library()
    cs = [
        Control(
            g,
            TeamHierarchy(robots, {"scouts": frozenset("ab"), "guards": frozenset("cd")}),
            r,
            resolve=lib,
            atomic=rec.atomic(r),
            channels=net.factory(r),
            observer=Outcomes(),
        )
        for r in robots
    ]
    async with asyncio.timeout(5):
        await asyncio.gather(*(c.run() for c in cs))
    assert {r: rec.ran(r) for r in robots} == {"a": ["scout"], "b": ["scout"], "c": ["guard"], "d": ["guard"]}
    assert outcomes == [] and net.sent == []


# -- chaos: the switch invariant and the kill-detector nemesis ---------------------------------------


def _final(robot: str, *switches: tuple[float, float]) -> object:
    from bite.bus import Preemption, RobotState, Stats

    pre = [
        Preemption(
            behavior="triangle",
            handler="regroup",
            cause_robot="c",
            detected_at=d,
            switched_at=s,
            members=["a", "b", "c"],
        )
        for d, s in switches
    ]
    return RobotState(sender=robot, status="done", stats=Stats(preemptions=pre))


def test_the_switch_invariant_wants_every_member_that_finished_switched_within_the_bound() -> None:
    """Every member of an interrupt's subteam that ended done switched within alarm_ack_timeout
    (+ grace) of the detection; one that never did, or too late, is a violation; a killed one is not judged."""
    from bite.chaos.history import AgentEnd, History, Note
    from bite.chaos.interrupts import check_switches

    from conftest import ROOT

    team = load_team(ROOT / "examples" / "formation" / "formation_emergency.yaml")
    h = History("kill-detector", 0, ["a", "b", "c"])
    h.ends = [AgentEnd(robot=r, process=r, exit_code=0, status="done") for r in "abc"]
    h.finals = {"a": _final("a", (10.0, 10.004)), "b": _final("b", (10.0, 10.003)), "c": _final("c", (10.0, 10.001))}
    assert check_switches(h, team) == []  # type: ignore[arg-type]
    h.finals["b"] = _final("b", (10.0, 12.0))
    h.finals.pop("a")
    found = [v.detail for v in check_switches(h, team)]  # type: ignore[arg-type]
    assert found == [
        "a never switched on c's interrupt of triangle",
        "b switched 2.000 s after c saw triangle's interrupt",
    ]
    h.notes.append(Note(t=10.0, event="killed", detail={"process": "a"}))
    assert [v.detail for v in check_switches(h, team)] == [found[1]]  # type: ignore[arg-type]
    h.notes.clear()
    late = _final("b", (10.0, 10.002)).stats.preemptions  # type: ignore[attr-defined]
    h.ends[1] = AgentEnd(robot="b", process="b", exit_code=0, status="done", preemptions=late)
    h.ends[0] = AgentEnd(robot="a", process="a", exit_code=0, status="done", preemptions=late)
    assert check_switches(h, team) == []  # type: ignore[arg-type]  # the reports, newer than the states


@pytest.mark.slow
def test_bite_chaos_kills_the_detector_after_its_alarm_and_every_other_member_switches(tmp_path: Path) -> None:
    """`bite chaos --faults kill-detector` on the formation emergency: the robot that raised the
    interrupt is killed the moment its alarm is on the router; the switch invariant (and every
    other) holds: the two others switched within the bound and finished."""
    import json
    import subprocess
    import sys

    from conftest import ROOT

    spec = ROOT / "examples" / "formation" / "formation_emergency.yaml"
    out = tmp_path / "chaos"
    cmd = [sys.executable, "-m", "bite_cli.main", "chaos", str(spec), "--faults", "kill-detector", "--runs", "1"]
    cmd += ["--driver", "kinematic", "--speed", "10", "--out", str(out)]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=110, cwd=ROOT)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert any(line.split()[:3] == ["kill-detector", "switch", "1"] for line in proc.stdout.splitlines()), proc.stdout
    history = json.loads(next(out.glob("kill-detector-*/history.json")).read_text())
    (killed,) = [n["detail"]["robot"] for n in history["notes"] if n["event"] == "killed_detector"]
    survivors = [e for e in history["ends"] if e["robot"] != killed]
    assert len(survivors) == 2 and all(e["status"] == "done" for e in survivors)
    assert all([p["cause_robot"] for p in e["preemptions"]] == [killed] for e in survivors)


@pytest.mark.slow
async def test_a_member_cut_off_when_the_alarm_went_out_switches_once_the_partition_heals(tmp_path: Path) -> None:
    """a's link to the router is blackholed from the mission's start until b's alarm is on the
    router (shorter than the lease, so a stays a member): a missed the alarm, learns it when the
    link heals, and switches then; the mission still ends done on all three."""
    import os

    from bite.agent.config import read_report
    from bite.bus import AlarmAck, AlarmMessage, BusConfig, RobotState, Router, Tap
    from bite.chaos.proxy import LinkProxy
    from bite.team.runner import agent_command, team_config

    (tmp_path / "patrol_tasks.py").write_text(PATROL_TASKS)
    spec = tmp_path / "patrol.yaml"
    spec.write_text(PATROL_RUN)
    team = load_team(spec)
    template = team_config(team, driver={"kind": "kinematic"})
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    async with Router() as router, Tap(team.spec.mission, BusConfig(connect=router.endpoints)) as tap:
        host, port = router.endpoints[0].removeprefix("tcp/").rsplit(":", 1)
        proxy = LinkProxy("a", (host, int(port)))
        async with asyncio.TaskGroup() as tg:
            serving = tg.create_task(proxy.serve())
            procs = {}
            for r in team.robots:
                via = (proxy.endpoint,) if r == "a" else router.endpoints
                cfg = msgspec.structs.replace(template, robot=r, bus=msgspec.structs.replace(template.bus, connect=via))
                procs[r] = await asyncio.create_subprocess_exec(
                    *agent_command(cfg, tmp_path / f"{r}.json"), env=env, start_new_session=True
                )
            try:
                cut = False
                async with asyncio.timeout(60):
                    async for ev in tap.events():
                        m = ev.message
                        if isinstance(m, RobotState) and m.sender == "a" and m.status == "running" and not cut:
                            proxy.blackhole(True)  # a's beat has begun: b sees the intruder 1 s later
                            cut = True
                        elif isinstance(m, AlarmMessage) and not isinstance(m, AlarmAck) and cut:
                            healed_at = ev.t
                            proxy.blackhole(False)  # a missed the alarm; the link comes back
                            break
                    codes = {r: await p.wait() for r, p in procs.items()}
            finally:
                for p in procs.values():
                    if p.returncode is None:
                        p.kill()
                        await p.wait()
                serving.cancel()
    by = {r: read_report(tmp_path / f"{r}.json", r, codes[r]) for r in team.robots}
    assert all(r.status == "done" for r in by.values()), {r: x.error for r, x in by.items()}
    (pa,) = by["a"].stats.preemptions
    assert pa.cause_robot == "b" and pa.switched_at >= healed_at  # it switched once the link was back


async def test_the_detector_sends_again_once_and_records_who_did_not_ack() -> None:
    """After alarm_ack_timeout the detector puts its alarm once more and records each live
    member that did not acknowledge (a gone one is left to the lease); a teammate's alarm reaches
    the kernel, and an ack is counted for the detector."""
    from bite.bus import AlarmAck, Alarms, Keys

    class FakeBus:
        robot = "b"
        keys = Keys("m")

        def __init__(self) -> None:
            self.put: list[tuple[str, object]] = []
            self.again = asyncio.Event()
            self.sent_log = type("Log", (), {"add": lambda *a, **k: None})()
            self.codec = type("C", (), {"encode": lambda self, m: b""})()

        def alive(self) -> frozenset[str]:
            return frozenset("abc")  # d is gone

        def publish(self, key: str, msg: object, **kw: object) -> None:
            self.put.append((key, msg))
            if len(self.put) == 2:
                self.again.set()

    bus = FakeBus()
    alarms = Alarms(bus, ack_timeout=0.01)  # type: ignore[arg-type]
    heard: list[Alarm] = []
    alarms.deliver = heard.append
    alarm = Alarm(("patrol",), 1, 0, "regroup", "next", "b", 100.0)
    alarms.raise_alarm(alarm, "team", frozenset("abcd"))
    fields = {"instance": alarm.instance, "path": ["patrol"], "epoch": 1, "handler": "regroup", "cause": "b"}
    alarms.heard(AlarmAck(sender="a", detected_at=100.0, **fields))  # type: ignore[arg-type]
    async with asyncio.timeout(5):
        await bus.again.wait()
    assert [k.split("/")[-2:] for k, _ in bus.put] == [["alarm", "b"], ["alarm", "b"]]
    assert alarms.unacked == ["patrol: c"]  # a acked; d is not alive: the lease decides
    assert heard == []  # b's own alarm, echoed in a's ack, is not handed back to b's kernel
    alarms.close()


async def test_an_alarm_for_an_older_entry_is_ignored_and_one_that_came_early_applies_on_entry() -> None:
    """An alarm numbered for an entry already left (epoch 0) changes nothing; one that reached a
    robot before it entered the behavior switches it as soon as it enters (the behavior under it,
    started as it was expanded, is stopped at once), and its ack tells the rest."""
    rec = Recorder({"beat_a": forever, "beat_b": forever, "beat_c": forever})
    cs, _facts, links = team_of(patrol_graph(), rec)
    a = cs[0]
    a.alarm(Alarm(("patrol",), 0, 0, "regroup", "next", "b", 1.0))  # stale: ignored
    a.alarm(Alarm(("patrol",), 1, 0, "regroup", "next", "b", 1.0))  # early: kept for entry 1
    async with asyncio.timeout(5):
        await asyncio.gather(*(c.run() for c in cs))
    assert rec.ran("a") == ["beat_a", "regroup", "home"]  # a switched on entering patrol: its beat,
    assert ("a", "stop", "beat_a") in rec.events  # started as patrol was expanded, was stopped at once
    assert {r: rec.ran(r)[-2:] for r in "bc"} == {"b": ["regroup", "home"], "c": ["regroup", "home"]}
    assert [s[0] for s in links["a"].switches] == ["a"] and not links["a"].sent
