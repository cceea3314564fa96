"""bite chaos: the link proxy, the nemesis's plans, the checker's invariants, lab mode, and quick real runs."""

from __future__ import annotations

import asyncio
import json
import subprocess
import sys
from pathlib import Path

import pytest

from bite.bus import Router, free_port
from bite.bus.keyexpr import Keys
from bite.bus.messages import DecisionRecord
from bite.bus.rogue import RogueClient
from bite.chaos import FAULTS, History, LinkProxy, check, link_profile, plan
from bite.chaos.checker import fault_class
from bite.chaos.history import AgentEnd, Liveness
from bite.chaos.lab import OPERATOR, Lab
from bite.chaos.linkprofile import LinkProfile
from bite.chaos.procs import rejections
from bite.chaos.witness import Witness
from bite.errors import ConfigError
from bite.spec import load_team

from conftest import FORMATION, ROOT

# -- the proxy -------------------------------------------------------------------------------------


async def _echo_server() -> tuple[asyncio.Server, int]:
    async def echo(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        while data := await reader.read(65536):
            writer.write(data)
            await writer.drain()
        writer.close()

    server = await asyncio.start_server(echo, "127.0.0.1", 0)
    return server, server.sockets[0].getsockname()[1]


async def test_the_proxy_relays_in_order_under_delay_and_jitter() -> None:
    """Bytes sent through a delaying, jittering proxy come back complete and in order."""
    server, port = await _echo_server()
    proxy = LinkProxy("t", ("127.0.0.1", port), LinkProfile("j", delay_ms=2.0, jitter_ms=10.0), seed=1)
    async with server, asyncio.TaskGroup() as tg:
        relay = tg.create_task(proxy.serve())
        reader, writer = await asyncio.open_connection("127.0.0.1", proxy.port)
        sent = b"".join(i.to_bytes(4, "big") for i in range(2000))
        for k in range(0, len(sent), 1000):
            writer.write(sent[k : k + 1000])
            await writer.drain()
        async with asyncio.timeout(20):
            got = await reader.readexactly(len(sent))
        writer.close()
        relay.cancel()
    assert got == sent
    assert proxy.connections == 1


async def test_a_blackholed_link_holds_bytes_until_healed_and_reset_aborts() -> None:
    """During a blackhole nothing passes; after healing the held bytes arrive; reset closes the link."""
    server, port = await _echo_server()
    proxy = LinkProxy("t", ("127.0.0.1", port))
    async with server, asyncio.TaskGroup() as tg:
        relay = tg.create_task(proxy.serve())
        reader, writer = await asyncio.open_connection("127.0.0.1", proxy.port)
        writer.write(b"before")
        async with asyncio.timeout(10):
            assert await reader.readexactly(6) == b"before"
        proxy.blackhole(True)
        writer.write(b"held")
        await writer.drain()
        with pytest.raises(TimeoutError):
            async with asyncio.timeout(0.5):
                await reader.readexactly(4)
        proxy.blackhole(False)
        async with asyncio.timeout(10):
            assert await reader.readexactly(4) == b"held"
        proxy.reset()
        async with asyncio.timeout(10):
            assert await reader.read(10) == b""  # the agent's side sees its connection end
        writer.close()
        relay.cancel()
    assert proxy.resets == 1


def test_link_profiles_are_named_and_unknown_ones_refused() -> None:
    """The three profiles exist, wifi shapes the link, and an unknown name lists the known ones."""
    assert not link_profile("loopback").shaped
    wifi = link_profile("wifi-80211b")
    assert wifi.shaped and wifi.bandwidth_bps > 1e6 and wifi.stall_rate > 0
    assert "Mb/s" in wifi.describe()
    with pytest.raises(ConfigError, match="wifi-80211b"):
        link_profile("carrier-pigeon")


# -- the nemesis -----------------------------------------------------------------------------------


def test_plans_are_replayable_from_their_seed_and_pauses_straddle_the_lease() -> None:
    """The same seed gives the same plan; even seeds pause shorter than the lease, odd ones longer."""
    robots = ["a", "b", "c"]
    for f in FAULTS:
        assert plan(f, 7, robots, 2.0) == plan(f, 7, robots, 2.0)
    assert plan("pause", 4, robots, 2.0).duration < 2.0 < plan("pause", 5, robots, 2.0).duration
    side = plan("partition", 3, robots, 2.0).targets
    assert 1 <= len(side) < len(robots)
    with pytest.raises(ValueError, match="unknown fault"):
        plan("meteor", 0, robots, 2.0)


# -- the checker -----------------------------------------------------------------------------------


def _rec(sender: str, instance: str, point: str, kind: str, result: str, protocol: str = "SF1", ms: float = 1.0):  # type: ignore[no-untyped-def]
    return DecisionRecord(
        sender=sender,
        instance=instance,
        point=point,
        kind=kind,
        protocol=protocol,
        subteam="team",
        members=["a", "b", "c"],
        result=result,
        ms=ms,
    )


def _history(fault: str, records: list[DecisionRecord], statuses: dict[str, str] | None = None) -> History:
    h = History(fault, 0, ["a", "b", "c"])
    h.decisions = records
    for r, st in (statuses or {"a": "done", "b": "done", "c": "done"}).items():
        h.ends.append(AgentEnd(robot=r, process=r, exit_code=0 if st == "done" else 1, status=st, error="x"))
    return h


def test_the_checker_passes_a_clean_history() -> None:
    """Agreeing, valid, quick decisions and a completed mission break no invariant."""
    team = load_team(str(FORMATION), "1")
    recs = [_rec(r, "get_ready~decide~1", "get_ready", "decide", "triangle") for r in "abc"]
    recs += [_rec(r, "w~allocate~1", "walk_t", "allocate", "a=lead_t,b=follow_left,c=follow_right") for r in "abc"]
    assert check(_history("delay", recs), team, 2.0) == []


def test_a_split_is_a_violation_when_claimed_and_when_reported_as_success() -> None:
    """SF1 promises agreement under delay; under a partition it does not, but a split run called ok is flagged."""
    team = load_team(str(FORMATION), "1")
    recs = [_rec("a", "i", "get_ready", "decide", "triangle"), _rec("b", "i", "get_ready", "decide", "column")]
    claimed = check(_history("delay", recs), team, 2.0)
    assert [v.invariant for v in claimed] == ["agreement"] and "split" in claimed[0].detail
    hidden = check(_history("partition", recs), team, 2.0)
    assert [v.invariant for v in hidden] == ["agreement"] and "reported as success" in hidden[0].detail
    reported = _history("partition", recs, {"a": "failed", "b": "done", "c": "done"})
    assert check(reported, team, 2.0) == []
    assert reported.noted("unclaimed_split")


def test_invalid_choices_and_allocations_break_validity() -> None:
    """A non-candidate, a bogus child, a robot placed twice, an empty fallback and an unstaffed child are found."""
    team = load_team(str(FORMATION), "1")
    recs = [
        _rec("a", "i1", "get_ready", "decide", "no_such_behavior"),
        _rec("a", "i2", "walk_t", "allocate", "a=lead_t,b=nowhere"),
        _rec("a", "i3", "walk_t", "allocate", "a=lead_t,b=lead_t,c=follow_left"),
        _rec("a", "i4", "get_ready", "decide", ""),
    ]
    found = [v.detail for v in check(_history("forge", recs), team, 2.0)]
    assert any("not a candidate" in d for d in found)
    assert any("'nowhere' is not a child" in d for d in found)
    assert any("follow_right unstaffed" in d for d in found)
    assert any("no result recorded" in d for d in found)


def test_termination_bounds_come_from_the_protocol_timeout_and_the_lease() -> None:
    """An S3 instance may take its 30 s timeout plus lease plus grace, an SF1 one may not."""
    team = load_team(str(FORMATION), "1")
    ok = [_rec("a", "t", "triangle", "terminate", "-", protocol="S3", ms=33_000.0)]
    assert check(_history("delay", ok), team, 2.0, grace_s=2.0) == []
    late = [_rec("a", "d", "get_ready", "decide", "triangle", ms=6_000.0)]
    assert [v.invariant for v in check(_history("delay", late), team, 2.0)] == ["termination"]


def test_integrity_flags_crashes_forged_failures_and_an_unrefused_duplicate() -> None:
    """A traceback, a mission downed by forgery and two agents of one id that both ran are violations."""
    team = load_team(str(FORMATION), "1")
    h = _history("forge", [], {"a": "done", "b": "failed", "c": "done"})
    h.lab = True  # in lab mode forged input must take no agent down
    h.ends[0] = AgentEnd(robot="a", process="a", exit_code=1, status="failed", traceback="Traceback\nKeyError: 'x'")
    found = [v.detail for v in check(h, team, 2.0) if v.invariant == "integrity"]
    assert any("KeyError" in d for d in found) and any("b ended failed" in d for d in found)
    dup = _history("duplicate", [])
    dup.ends.append(AgentEnd(robot="a", process="a#dup", exit_code=0, status="done"))
    assert any("both agents ran" in v.detail for v in check(dup, team, 2.0))
    dup.ends[-1] = AgentEnd(robot="a", process="a#dup", exit_code=1, status="failed", error="a is already running")
    assert any("refused with exit 1, not 2" in v.detail for v in check(dup, team, 2.0))
    dup.ends[-1] = AgentEnd(robot="a", process="a#dup", exit_code=2, status="failed", error="a is already running")
    assert check(dup, team, 2.0) == []


def test_a_written_history_reads_back_and_checks_the_same(tmp_path: Path) -> None:
    """History.write then History.read gives the same records, notes and ends, so a run can be re-checked."""
    team = load_team(str(FORMATION), "1")
    recs = [_rec("a", "i", "get_ready", "decide", "triangle"), _rec("b", "i", "get_ready", "decide", "column")]
    h = _history("delay", recs)
    h.note(1.0, "fault_start", fault="delay")
    h.write(tmp_path / "history.json")
    back = History.read(tmp_path / "history.json")
    assert back.decisions == h.decisions and back.ends == h.ends and back.notes == h.notes
    assert check(back, team, 2.0) == check(h, team, 2.0) != []


def test_pause_faults_are_judged_by_their_length_and_rejections_are_classed() -> None:
    """A pause's guarantee depends on shorter/longer than the lease; dropped messages are counted by class."""
    h = History("pause", 0, ["a"])
    h.note(0.0, "plan", vs_lease="shorter")
    assert fault_class(h) == "pause-short"
    log = "\n".join(
        json.dumps({"event": "message_dropped", "reason": r})
        for r in ("malformed message: x", "message of 9 bytes exceeds the cap of 1", "sender 'b' does not match key")
    )
    assert rejections(log + "\nnot json") == {"malformed": 1, "oversized": 1, "impersonation": 1}


def test_lab_forgery_must_change_nothing_and_never_get_past_the_acl() -> None:
    """In lab mode a forged message the witness saw arrive, or a stranger's token, breaks integrity."""
    team = load_team(str(FORMATION), "1")
    h = _history("forge", [])
    h.lab = True
    h.forged = {"mallory:done": 6, "insider-a:inform": 2, "mallory:victim_token": 2}
    h.reached = {"mallory:done": 0}
    assert check(h, team, 2.0) == []
    assert h.denied() == {"mallory:done": 6, "insider-a:inform": 2}  # a token under a real id is not witnessed
    h.reached = {"insider-a:inform": 1}
    h.liveness.append(Liveness(t=1.0, robot="zz-mallory", kind="joined"))
    found = [v.detail for v in check(h, team, 2.0) if v.invariant == "integrity"]
    assert any("1 forged insider-a:inform message(s) got past the ACL" in d for d in found)
    assert any("'zz-mallory' got past the ACL" in d for d in found)


def test_plain_forgery_promises_an_end_with_a_cause_within_the_mission_bound_and_counted_refusals() -> None:
    """On a plain router a stranded agent is noted, not failed, while the cap is under mission_timeout."""
    team = load_team(str(FORMATION), "1")
    h = _history("forge", [], {"a": "done", "b": "failed", "c": "done"})  # b failed with an error: allowed
    h.ends[2] = AgentEnd(robot="c", process="c", exit_code=130, status="stopped", error="stopped", hung=True)
    h.note(60.0, "cap_reached", cap_s=60.0)
    assert check(h, team, 2.0) == []
    assert [n.detail["process"] for n in h.noted("stranded")] == ["c"]
    h.notes = [n for n in h.notes if n.event != "cap_reached"]
    h.note(700.0, "cap_reached", cap_s=700.0)  # past mission_timeout + lease + grace: a real hang
    assert [v.invariant for v in check(h, team, 2.0)] == ["termination"]
    h.ends[1] = AgentEnd(robot="b", process="b", exit_code=1, status="failed", error="no report (killed?)")
    h.forged, h.reached = {"stranger:garbage": 2}, {"stranger:garbage": 2}  # arrived, and nobody refused it
    found = [v.detail for v in check(h, team, 2.0) if v.invariant == "integrity"]
    assert any("b ended failed without a cause" in d for d in found)
    assert any("2 malformed payload(s) arrived, none refused" in d for d in found)
    flood = _history("flood", [], {"a": "done", "b": "failed", "c": "done"})
    assert any("b ended failed" in v.detail for v in check(flood, team, 2.0))  # a plain flood must change nothing


async def test_the_witness_sees_what_the_acl_lets_through_and_nothing_it_denies(tmp_path: Path) -> None:
    """On a lab router robot a's put under its own key reaches the witness; its put under b's key does not."""
    pytest.importorskip("cryptography")
    team = load_team(str(FORMATION), "1")
    lab = Lab.make(team, tmp_path, free_port())
    keys = Keys(team.spec.mission)
    async with Router(config_file=str(lab.router_file)), Witness(team.spec.mission, lab.client(OPERATOR, 2000)) as w:
        async with RogueClient(lab.client("a", 2000)) as a:
            forged, own = b"forged under b's key", b"a's own marker"
            w.register(forged, "a:forged")
            w.register(own, "a:own")
            assert a.put(keys.inform("team", "b"), forged)  # zenoh accepts it locally; the router denies it
            async with asyncio.timeout(10):
                while not w.reached.get("a:own"):  # re-sent while the routes settle; order per publisher holds
                    a.put(keys.inform("team", "a"), own)
                    await asyncio.sleep(0.05)
    assert "a:forged" not in w.reached


# -- a real run ------------------------------------------------------------------------------------


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_bite_chaos_quick_runs_real_processes_and_prints_the_table(tmp_path: Path) -> None:
    """`bite chaos --quick` runs kill, pause and forge against real agents and prints every invariant's row."""
    out = tmp_path / "chaos"
    cmd = [sys.executable, "-m", "bite_cli.main", "chaos", str(FORMATION), "--quick", "--out", str(out), "--cap", "30"]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=280, cwd=ROOT)
    assert proc.returncode in (0, 1), proc.stderr  # 1 means it found violations: findings, not errors
    for fault in ("kill", "pause", "forge"):
        for inv in ("agreement", "validity", "termination", "integrity"):
            assert any(line.split()[:2] == [fault, inv] for line in proc.stdout.splitlines()), proc.stdout
        history = json.loads(next(out.glob(f"{fault}-*/history.json")).read_text())
        assert history["decisions"], f"{fault}: the tap recorded no decision"
        assert any(n["event"] == "fault_start" for n in history["notes"])
    assert (proc.returncode == 1) == ("replay: bite chaos" in proc.stdout)
    assert (out / "table.txt").read_text().startswith("fault")


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_bite_chaos_lab_forge_changes_nothing_and_every_forgery_is_denied(tmp_path: Path) -> None:
    """`bite chaos --lab --faults forge`: mallory and an insider forge, the ACL denies all, the team ends done."""
    pytest.importorskip("cryptography")
    out = tmp_path / "chaos"
    cmd = [sys.executable, "-m", "bite_cli.main", "chaos", str(FORMATION), "--lab", "--faults", "forge", "--runs", "1"]
    proc = subprocess.run(
        [*cmd, "--out", str(out), "--cap", "30"], capture_output=True, text=True, timeout=110, cwd=ROOT
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    history = json.loads((out / "forge-0" / "history.json").read_text())
    assert history["lab"] and (out / "forge-0" / "pki" / "mallory.pem").exists()
    assert [e["status"] for e in history["ends"]] == ["done", "done", "done"]
    forgers = {k.split(":")[0] for k in history["forged"]}
    assert "mallory" in forgers and any(f.startswith("insider-") for f in forgers)
    assert history["forged"].get("mallory:inform") and not any(history["reached"].values())
    rows = [ln.split() for ln in proc.stdout.splitlines() if ln.startswith("forge ") and ":" in ln]
    assert rows and all(r[2] == r[3] for r in rows if r[3].isdigit())  # every witnessed class: denied == sent
    assert "denied by the router" in proc.stdout


# -- bite experiment --link -------------------------------------------------------------------------


@pytest.mark.slow
async def test_an_experiment_under_a_link_profile_goes_through_one_proxy_per_robot(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """With --link every robot's traffic passes its own shaped proxy, and the run still succeeds."""
    import bite.team.experiment as experiment

    made: list[LinkProxy] = []

    class Counted(LinkProxy):
        def __init__(self, *args: object, **kwargs: object) -> None:
            super().__init__(*args, **kwargs)  # type: ignore[arg-type]
            made.append(self)

    monkeypatch.setattr(experiment, "LinkProxy", Counted)
    rows = await experiment.run_experiment(str(FORMATION), ["4"], 1, speed=20.0, link=link_profile("wifi-80211b"))
    assert [r.success for r in rows] == [True]
    assert len(made) == 3 and all(p.profile.name == "wifi-80211b" and p.relayed > 0 for p in made)


def test_an_unknown_link_profile_is_refused_before_running(tmp_path: Path) -> None:
    """`bite experiment --link nowhere` exits 2 and names the known profiles."""
    from typer.testing import CliRunner

    from bite_cli.main import app

    result = CliRunner().invoke(app, ["experiment", str(FORMATION), "--link", "nowhere", "--out", str(tmp_path)])
    assert result.exit_code == 2 and "wifi-80211b" in result.output


def test_a_resumed_member_that_blames_a_teammate_breaks_termination() -> None:
    """After a pause longer than the lease the resumed robot's error must name itself, not a teammate."""
    team = load_team(str(FORMATION), "1")
    h = _history("pause", [], {"a": "failed", "b": "failed", "c": "failed"})
    h.note(0.0, "plan", vs_lease="longer")
    h.note(1.0, "paused", process="c")
    h.ends[2] = AgentEnd(robot="c", process="c", exit_code=1, status="failed", error="robot 'b' was lost (liveliness)")
    assert [v.invariant for v in check(h, team, 2.0)] == ["termination"]
    h.ends[2] = AgentEnd(
        robot="c", process="c", exit_code=1, status="failed", error="robot 'c' was dropped by its team"
    )
    assert check(h, team, 2.0) == []


def test_the_replay_command_of_a_failing_run_is_the_same_run() -> None:
    """The printed replay parses back to the failing run's fault and seed and to every option that
    shapes a run (a replay at the default speed could pass where the run failed)."""
    import typer

    from bite.chaos import replay_command
    from bite_cli.main import app

    shape = {"driver": "aibo", "speed": 8.0, "link": "lossy", "cap": 40.0, "grace": 1.0}
    line = replay_command("s.yaml", "7", True, "partition", 10, shape, Path("out/replay"))
    chaos = typer.main.get_command(app).commands["chaos"]  # type: ignore[attr-defined]
    ctx = chaos.make_context("chaos", line.split()[2:])
    p = ctx.params
    assert (p["spec"], p["config"], p["lab"], p["faults"], p["runs"], p["seed"]) == (
        "s.yaml",
        "7",
        True,
        "partition",
        1,
        10,
    )
    assert (p["driver"], p["speed"], p["link"], p["cap"], p["grace"]) == ("aibo", 8.0, "lossy", 40.0, 1.0)
    assert p["out"] == "out/replay"


def test_the_headers_docs_reliability_shows_are_the_ones_bite_chaos_prints() -> None:
    """docs/reliability.md shows the table, the figures and the plain-router forged-message headers
    as ChaosResult prints them today (a doc that drifted once: 'denied by router' on a plain router)."""
    from bite.chaos import ChaosResult, FaultPlan, RunResult

    from conftest import ROOT

    doc = (ROOT / "docs" / "reliability.md").read_text()
    forged = RunResult(FaultPlan("forge", 0, 1.0), [], 1.0, "a:done", sent={"s:x": 1}, denied={"s:x": 0})
    text = ChaosResult([forged]).table() + "\n" + ChaosResult([forged]).figures()
    headers = [line for line in text.splitlines() if line.startswith("fault ")]
    assert len(headers) == 3 and "never arrived" in headers[2]
    for header in headers:
        assert header.rstrip() in doc, header
