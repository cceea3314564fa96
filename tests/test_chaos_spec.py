"""bite chaos on a spec it has not seen: forgeries from that spec, faults inside its span, honest verdicts."""

from __future__ import annotations

from pathlib import Path

import pytest

from bite.bus import BusConfig
from bite.bus.messages import DecisionRecord
from bite.chaos import History, check, plan, run_cap
from bite.chaos.forge import Forger, point_of
from bite.chaos.history import AgentEnd
from bite.chaos.nemesis import FaultPlan, inject
from bite.chaos.report import RunResult
from bite.spec import load_team

from conftest import FORMATION

RELAY = Path(__file__).parent / "relay" / "relay.yaml"


def test_forgeries_come_from_the_spec_under_test() -> None:
    """The forger's valid results name the relay's own candidates and children, and its inform
    sets the relay's own facts (not the formation's progress)."""
    from bite.chaos.forge import _forged_facts
    from bite.interactions import s1, s2

    team = load_team(RELAY)
    f = Forger("relay", BusConfig(connect=("tcp/127.0.0.1:9",)), team.robots, team=team)
    assert point_of("muster~decide~1") == ("muster", "decide") and point_of("x.race~allocate~2") == ("race", "allocate")
    (vote, *others) = f._valid_results("a", "muster~decide~1")
    assert isinstance(vote, s1.VoteResult) and vote.winner in team.graph.behaviors["muster"].next
    assert not any(isinstance(m, s2.Award) for m in others)
    (award,) = f._valid_results("a", "race~allocate~1")
    assert isinstance(award, s2.Award)
    assert set(award.assignment) == {"a", "b", "c"} and set(award.assignment.values()) == set(
        team.graph.behaviors["race"].children
    )
    assert f._valid_results("a", "race~terminate~1") == []
    assert _forged_facts(team) == {"legs": 1e12, "ready": True}


def test_faults_start_inside_the_missions_span() -> None:
    """Given the span an undisturbed run took, every fault starts within its first 15-60 %."""
    robots = ["a", "b", "c"]
    for seed in range(20):
        for fault in ("kill", "pause", "partition", "forge", "flood", "router-restart"):
            p = plan(fault, seed, robots, 2.0, span_s=1.3)
            assert 0.19 <= p.at <= 0.79, (fault, seed, p.at)
        assert plan("duplicate", 2 * seed + 1, robots, 2.0, span_s=1.3).at <= 0.52
    assert plan("kill", 3, robots, 2.0).targets == plan("kill", 3, robots, 2.0, span_s=1.3).targets  # same draw order


class _Cluster:
    """What inject asks of a team, with every agent already exited."""

    def __init__(self, alive: set[str]) -> None:
        self.alive = alive
        self.notes: list[tuple[str, dict[str, object]]] = []
        self.killed: list[str] = []

    def note(self, event: str, **detail: object) -> None:
        self.notes.append((event, detail))

    def running(self, process: str) -> bool:
        return process in self.alive

    def kill(self, robot: str) -> None:
        self.killed.append(robot)


async def test_a_fault_that_comes_after_every_agent_exited_is_not_applied() -> None:
    """A kill planned after the mission ended is noted as not applied (never as a fault that ran)."""
    p = FaultPlan("kill", 0, 1.5, 0.0, ("c",))
    done = _Cluster(set())
    await inject(p, done, ["a", "b", "c"])  # type: ignore[arg-type]
    assert done.killed == [] and [e for e, _ in done.notes] == ["fault_not_applied"]
    assert "every agent had exited" in str(done.notes[0][1]["why"])
    gone = _Cluster({"a", "b"})
    await inject(p, gone, ["a", "b", "c"])  # type: ignore[arg-type]
    assert gone.killed == [] and "c had exited" in str(gone.notes[0][1]["why"])
    running = _Cluster({"a", "b", "c"})
    await inject(p, running, ["a", "b", "c"])  # type: ignore[arg-type]
    assert running.killed == ["c"] and [e for e, _ in running.notes] == ["fault_start", "fault_end"]


def test_a_verdict_is_ok_only_for_an_applied_fault_the_team_came_through() -> None:
    """Not applied, and every agent failed where no agreement is promised, each read as what they are."""
    p = FaultPlan("partition", 0, 0.5, 3.0, ("c",))
    assert RunResult(p, [], 1.0, "").mark == "ok"
    assert RunResult(p, [], 1.0, "", not_applied="every agent had exited before 0.50 s").mark.startswith(
        "fault not applied"
    )
    failed = RunResult(p, [], 1.0, "", every_failed=True, unclaimed=1, agreeing=[])
    assert failed.mark.startswith(
        "every agent failed, 1 split(s) reported (no protocol promises agreement under partition)"
    )
    assert "ok" not in failed.mark


def test_an_unclaimed_split_is_noted_when_it_happened() -> None:
    """The checker's unclaimed_split note carries the time of the records that split, not 0."""
    team = load_team(str(FORMATION), "1")
    h = History("partition", 0, ["a", "b", "c"])

    def rec(sender: str, result: str) -> DecisionRecord:
        return DecisionRecord(
            sender=sender,
            instance="i",
            point="walk_t",
            kind="allocate",
            protocol="SF2",
            subteam="team",
            members=["a", "b"],
            result=result,
        )

    h.decisions = [rec("a", "a=lead_t,b=follow_left"), rec("b", "a=lead_t,b=follow_right")]
    h.decision_times = [1700000000.5, 1700000001.25]
    for r in "abc":
        h.ends.append(AgentEnd(robot=r, process=r, exit_code=1, status="failed", error="split"))
    check(h, team, 2.0)
    (note,) = h.noted("unclaimed_split")
    assert note.t == 1700000001.25


def test_the_cap_covers_every_points_own_bound() -> None:
    """The default cap leaves room for each point to wait out its timeout (two S3s in the formation)."""
    team = load_team(str(FORMATION), "1")
    assert run_cap(team, 2.0, 2.0, span_s=12.0) >= 2 * (30 + 2 + 2) + 2 * 12.0
    assert run_cap(load_team(RELAY), 2.0, 2.0, span_s=1.0) >= 60.0


@pytest.mark.slow
async def test_bite_chaos_on_the_relay_measures_its_span_and_forges_from_it(tmp_path: Path) -> None:
    """Real processes: an undisturbed relay first (its span), then a kill inside it and a forge
    whose valid results and facts come from the relay; no verdict reads ok unless it was applied."""
    from bite.chaos import run_chaos
    from bite.team.runner import team_config

    team = load_team(RELAY)
    template = team_config(team, driver={"kind": "kinematic"}, speed=5, log_level="warning")
    result = await run_chaos(team, template, ["kill", "forge"], 1, 0, tmp_path / "out")
    baseline, kill, forge = result.runs
    assert baseline.plan.fault == "none" and baseline.mark == "ok", baseline.violations
    assert result.span_s is not None and kill.plan.at < result.span_s
    for r in (kill, forge):
        assert (r.mark == "ok") == (not r.violations and not r.not_applied and not r.every_failed)
    forged = History.read(Path(forge.folder) / "history.json").forged
    assert forged.get("stranger:valid_result", 0) > 0 and forged.get("stranger:inform", 0) > 0


def test_a_duplicate_that_came_after_its_team_left_is_not_applied() -> None:
    """A duplicate started after the mission ended finds no one to join: not applied, not 'not refused'."""
    team = load_team(str(FORMATION), "1")
    h = History("duplicate", 1, ["a", "b", "c"])
    for r in "abc":
        h.ends.append(AgentEnd(robot=r, process=r, exit_code=0, status="done"))
    h.ends.append(
        AgentEnd(
            robot="c", process="c#dup", exit_code=1, status="failed", error="robot(s) a, b did not join within 30 s"
        )
    )
    assert check(h, team, 2.0) == []
    (note,) = h.noted("fault_not_applied")
    assert "started after its team had left" in str(note.detail["why"])
