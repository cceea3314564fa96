"""Whole teams on real Zenoh: in one process, as separate processes through a router, under faults."""

from __future__ import annotations

import asyncio
import contextlib
import json
import os
import shutil
import signal
import sys
from collections.abc import Awaitable
from pathlib import Path

import pytest

from bite.bus import Bus, BusConfig, BusEvents, RobotState, free_port
from bite.spec import load_team
from bite.team.runner import run_team, team_config

from conftest import FORMATION, ROOT

pytestmark = pytest.mark.slow
SPEED = "20"
GUARD = 60.0  # hang guard for whole runs, not a performance bound


@pytest.fixture
def spec_copy(tmp_path: Path) -> Path:
    """The formation example copied to a folder of its own (so its processes can be told apart)."""
    for f in ("formation.yaml", "formation_tasks.py"):
        shutil.copy(FORMATION.parent / f, tmp_path / f)
    return tmp_path / "formation.yaml"


@pytest.mark.parametrize("config", ["1", "vote"])
async def test_three_agents_in_one_process_complete_the_mission(config: str) -> None:
    """Three agents, each with its own Zenoh session through an embedded router, finish together."""
    states: list[RobotState] = []
    team = load_team(FORMATION, config)
    async with asyncio.timeout(GUARD):
        report = await run_team(team, team_config(team, speed=float(SPEED)), on_state=states.append)
    assert report.ok, [r.error for r in report.reports]
    assert [r.robot for r in report.reports] == ["a", "b", "c"]
    for r in report.reports:
        assert r.stats.decisions == 7 and r.stats.fallbacks == 0
    seen = {tuple(s.stack) for s in states}
    assert ("triangle", "walk_t", "lead_t") in seen and ("column", "line_walk", "follow_2") in seen
    kinds = report.kinds()
    assert kinds["s3.done"] == 2 * 3  # S3 at the end of triangle and of column, one "done" each
    votes = 3 if config == "vote" else 0  # points a, b and c
    assert kinds.get("s1.call", 0) == votes and kinds.get("s1.result", 0) == votes
    assert kinds.get("s1.ballot", 0) == 2 * votes  # N - 1 ballots per vote (the vote configuration uses S1)
    assert report.total("messages") == sum(kinds.values())


def start(*args: str, **kw: object) -> asyncio.subprocess.Process:
    return asyncio.create_subprocess_exec(*args, env={**os.environ, "PYTHONUNBUFFERED": "1"}, **kw)  # type: ignore[return-value]


async def start_router() -> tuple[asyncio.subprocess.Process, str]:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    proc = await start(
        sys.executable, "-m", "bite_cli.main", "router", "--listen", endpoint, stdout=asyncio.subprocess.PIPE
    )
    assert proc.stdout is not None
    line = await asyncio.wait_for(proc.stdout.readline(), 20)
    assert b"router listening" in line
    return proc, endpoint


async def start_agent(spec: Path, robot: str, endpoint: str, report: Path) -> asyncio.subprocess.Process:
    return await start(
        sys.executable,
        "-m",
        "bite_cli.agent",
        "--spec",
        str(spec),
        "--robot",
        robot,
        "--connect",
        endpoint,
        "--speed",
        SPEED,
        "--report",
        str(report),
        "--log-level",
        "warning",
    )


async def stop(proc: asyncio.subprocess.Process) -> None:
    if proc.returncode is None:
        proc.send_signal(signal.SIGINT)
        try:
            await asyncio.wait_for(proc.wait(), 10)
        except TimeoutError:
            proc.kill()
            await proc.wait()


async def test_three_agent_processes_through_a_router_process(spec_copy: Path, tmp_path: Path) -> None:
    """`bite router` plus three `bite-agent` processes started by hand complete the task."""
    router, endpoint = await start_router()
    try:
        agents = {r: await start_agent(spec_copy, r, endpoint, tmp_path / f"{r}.json") for r in "abc"}
        async with asyncio.timeout(GUARD):
            codes = {r: await p.wait() for r, p in agents.items()}
    finally:
        await stop(router)
    assert codes == {"a": 0, "b": 0, "c": 0}
    for r in "abc":
        rep = json.loads((tmp_path / f"{r}.json").read_text())
        assert rep["status"] == "done" and rep["stats"]["decisions"] == 7
        assert rep["stats"]["received"] > 0 and rep["stats"]["received_states"] > 0 and rep["stats"]["cpu_s"] > 0


@pytest.fixture
def aborting(spec_copy: Path) -> Path:
    """The formation example with ``on_member_lost: abort``."""
    spec_copy.write_text(spec_copy.read_text().replace("settings:\n", "settings:\n  on_member_lost: abort\n", 1))
    return spec_copy


async def test_a_killed_agent_is_noticed_and_the_others_stop_cleanly(aborting: Path, tmp_path: Path) -> None:
    """With ``on_member_lost: abort``, killing one agent mid-mission ends the others with a clear error."""
    spec_copy = aborting
    router, endpoint = await start_router()
    walking = asyncio.Event()
    monitor = Bus(
        "formation",
        "monitor",
        BusConfig(connect=(endpoint,)),
        events=BusEvents(state=lambda s: walking.set() if s.sender == "c" and "walk_t" in s.stack else None),
    )
    await monitor.start(monitor_states=True, token=False)
    agents = {r: await start_agent(spec_copy, r, endpoint, tmp_path / f"{r}.json") for r in "abc"}
    try:
        async with asyncio.timeout(GUARD):
            await walking.wait()
            agents["c"].kill()
            loop = asyncio.get_running_loop()
            t0 = loop.time()
            codes = {r: await agents[r].wait() for r in "ab"}
            noticed = loop.time() - t0
    finally:
        for p in agents.values():
            await stop(p)
        await monitor.close()
        await stop(router)
    assert codes == {"a": 1, "b": 1}
    for r in "ab":
        rep = json.loads((tmp_path / f"{r}.json").read_text())
        assert rep["status"] == "failed" and "'c' was lost" in rep["error"], rep
    print(f"survivors stopped {noticed:.2f} s after the kill")


@pytest.mark.parametrize("mode", ["--processes", "--in-process"])
async def test_ctrl_c_stops_the_team(spec_copy: Path, mode: str) -> None:
    """SIGINT to `bite run` stops every agent, closes everything, exits 130; the --json asked for
    says what was seen of the stopped run, the --plot draws the paths so far, and the stop message
    says the --record is complete up to the stop (it is: its summary was written)."""
    from bite.record import is_complete

    out, picture, recording = (spec_copy.parent / f for f in ("stopped.json", "stopped.png", "stopped.mcap"))
    extra = [mode] if mode == "--processes" else []
    extra += ["--json", str(out), "--plot", str(picture), "--record", str(recording)]
    proc = await start(
        sys.executable,
        "-m",
        "bite_cli.main",
        "run",
        str(spec_copy),
        *extra,
        "--speed",
        "1",
        stdout=asyncio.subprocess.PIPE,
        stderr=asyncio.subprocess.PIPE,
    )
    assert proc.stdout is not None
    async with asyncio.timeout(GUARD):
        while b"running" not in await proc.stdout.readline():
            pass
        proc.send_signal(signal.SIGINT)
        _, err = await proc.communicate()
    assert proc.returncode == 130, err.decode()
    assert b"stopped" in err
    assert processes_mentioning(str(spec_copy)) == []
    seen = json.loads(out.read_text())
    assert seen["ok"] is False and seen["stopped_by"] == "Ctrl-C"
    assert [r["robot"] for r in seen["robots"]] == ["a", "b", "c"]
    assert {r["status"] for r in seen["robots"]} <= {"stopped", "running"}  # its last state, as shown
    assert any(r["stack"] and r["pose"] for r in seen["robots"])  # where the robots were
    assert picture.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", err.decode()
    assert f"recording {recording} is complete up to the stop".encode() in err and is_complete(recording)


def processes_mentioning(text: str) -> list[int]:
    """Pids of processes (other than this one) whose command line contains ``text``."""
    pids = []
    for p in Path("/proc").iterdir():
        if p.name.isdigit() and int(p.name) != os.getpid() and text.encode() in _cmdline(p):
            pids.append(int(p.name))
    return pids


def _cmdline(p: Path) -> bytes:
    try:
        return (p / "cmdline").read_bytes()
    except OSError:
        return b""


def test_bite_run_prints_the_summary_and_writes_json(tmp_path: Path) -> None:
    """`bite run` on the example completes and reports task time, interaction split and traffic."""
    import subprocess

    out = tmp_path / "summary.json"
    result = subprocess.run(
        [sys.executable, "-m", "bite_cli.main", "run", str(FORMATION), "--speed", SPEED, "--json", str(out)],
        capture_output=True,
        text=True,
        timeout=GUARD,
        cwd=ROOT,
    )
    assert result.returncode == 0, result.stderr
    for needle in ("task time", "decide", "allocate", "terminate", "messages sent"):
        assert needle in result.stdout
    data = json.loads(out.read_text())
    assert data["ok"] and data["speed"] == float(SPEED) and len(data["robots"]) == 3
    for r in data["robots"]:  # what each heard of its teammates and the CPU it was given
        stats = r["stats"]
        assert stats["received"] > 0 and stats["received_states"] > 0
        assert stats["cpu_s"] > 0


@pytest.mark.parametrize(("model", "flavor"), [("ERS-210", "4.x"), ("ERS-220", "2.4")])
async def test_formation_through_other_aibo_models_and_flavors(model: str, flavor: str) -> None:
    """The team completes on simulated ERS-210 (Tekkotsu 4.x) and ERS-220 (2.4, WorldState format B)."""
    team = load_team(FORMATION)
    async with asyncio.timeout(GUARD):
        cfg = team_config(team, speed=float(SPEED), driver={"kind": "aibo", "model": model, "flavor": flavor})
        report = await run_team(team, cfg)
    assert report.ok, [r.error for r in report.reports]
    walked = {r: round(report.distance(r)) for r in team.robots}  # mm; a robot that never walked: 0
    # followers walk 4.1-5.7 m at x20 (the leader about 6 m), less when the machine is loaded
    assert report.world is not None and all(d > 3000 for d in walked.values()), (walked, report.switches)
    for r in report.reports:
        assert r.stats.extras["adapter.worldstate_per_s"] > 0 and r.stats.extras["adapter.garbled"] == 0


async def test_aibo_run_reports_formation_error_distance_and_plot(tmp_path: Path) -> None:
    """An AIBO-backed run reports formation error and distance, and --plot draws a PNG."""
    pytest.importorskip("matplotlib")
    from bite.team.plot import plot_run

    team = load_team(FORMATION)
    async with asyncio.timeout(GUARD):
        report = await run_team(team, team_config(team, speed=float(SPEED)))
    assert report.ok
    mean, worst = report.extra("formation_error.mean"), report.extra("formation_error.max", "max")
    assert mean is not None and worst is not None and 0 <= mean <= worst
    assert len(report.switches) >= 3  # every robot switched from triangle to column
    out = tmp_path / "run.png"
    plot_run(report, team, str(out))
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


async def test_sigterm_stops_an_agent_in_order(spec_copy: Path, tmp_path: Path) -> None:
    """SIGTERM (docker stop, systemd) stops a waiting agent cleanly with exit 143 and a report."""
    router, endpoint = await start_router()
    try:
        proc = await start_agent(spec_copy, "a", endpoint, tmp_path / "a.json")  # b and c never come
        joined = asyncio.Event()
        monitor = Bus(
            "formation",
            "monitor",
            BusConfig(connect=(endpoint,)),
            events=BusEvents(state=lambda s: joined.set() if s.sender == "a" else None),
        )
        await monitor.start(monitor_states=True, token=False)
        try:
            async with asyncio.timeout(GUARD):
                await joined.wait()
                proc.terminate()
                code = await proc.wait()
        finally:
            await monitor.close()
    finally:
        await stop(router)
    assert code == 143
    assert json.loads((tmp_path / "a.json").read_text())["status"] == "stopped"


@pytest.fixture
def reallocating(spec_copy: Path) -> Path:
    """The formation example, whose ``on_member_lost`` is the default: ``reallocate``."""
    assert "on_member_lost" not in spec_copy.read_text()
    return spec_copy


async def test_with_reallocate_the_team_loses_its_leader_and_finishes_with_a_new_one(
    reallocating: Path, tmp_path: Path
) -> None:
    """on_member_lost: reallocate: the column's leader is killed; the survivors re-allocate and finish."""
    spec_copy = reallocating
    router, endpoint = await start_router()
    in_column = asyncio.Event()
    stacks: list[tuple[str, tuple[str, ...]]] = []

    def seen(s: RobotState) -> None:
        stacks.append((s.sender, tuple(s.stack)))
        if s.sender == "a" and "lead_c" in s.stack:
            in_column.set()

    monitor = Bus("formation", "monitor", BusConfig(connect=(endpoint,)), events=BusEvents(state=seen))
    await monitor.start(monitor_states=True, token=False)
    agents = {r: await start_agent(spec_copy, r, endpoint, tmp_path / f"{r}.json") for r in "abc"}
    try:
        async with asyncio.timeout(GUARD):
            await in_column.wait()
            killed_at = len(stacks)
            agents["a"].kill()  # the column's leader
            codes = {r: await agents[r].wait() for r in "bc"}
    finally:
        for p in agents.values():
            await stop(p)
        await monitor.close()
        await stop(router)
    assert codes == {"b": 0, "c": 0}, [json.loads((tmp_path / f"{r}.json").read_text())["error"] for r in "bc"]
    after = {r: {st[-1] for who, st in stacks[killed_at:] if who == r and st} for r in "bc"}
    assert "lead_c" in after["b"] | after["c"]  # a survivor took the lead
    for r in "bc":
        rep = json.loads((tmp_path / f"{r}.json").read_text())
        assert rep["status"] == "done" and any("line_walk~allocate~2" in i for i in rep["stats"]["commits"])


async def test_a_member_stopped_past_the_lease_learns_it_was_dropped_and_the_rest_finish(
    reallocating: Path, tmp_path: Path
) -> None:
    """SIGSTOP b in the triangle for 4 leases, then SIGCONT: a and c drop it, re-allocate and finish;
    b stops, naming itself."""
    spec_copy = reallocating
    router, endpoint = await start_router()
    in_triangle = asyncio.Event()
    dropped_b: set[str] = set()  # who says it dropped b (a final state lists it)

    def seen(s: RobotState) -> None:
        if s.sender == "a" and "walk_t" in s.stack:  # the triangle: b is needed for the rest
            in_triangle.set()
        if "b" in s.dropped:
            dropped_b.add(s.sender)

    monitor = Bus("formation", "monitor", BusConfig(connect=(endpoint,)), events=BusEvents(state=seen))
    await monitor.start(monitor_states=True, token=False)
    agents = {r: await start_agent(spec_copy, r, endpoint, tmp_path / f"{r}.json") for r in "abc"}
    try:
        async with asyncio.timeout(GUARD):
            await in_triangle.wait()
            agents["b"].send_signal(signal.SIGSTOP)
            await asyncio.sleep(8.0)  # the fault itself: 4 x the 2 s lease
            agents["b"].send_signal(signal.SIGCONT)
            codes = {r: await agents[r].wait() for r in "abc"}
    finally:
        for p in agents.values():
            with contextlib.suppress(ProcessLookupError):
                p.send_signal(signal.SIGCONT)
            await stop(p)
        await monitor.close()
        await stop(router)
    reports = {r: json.loads((tmp_path / f"{r}.json").read_text()) for r in "abc"}
    assert dropped_b == {"a", "c"}, "the router never dropped b: the fault did not happen"
    assert codes == {"a": 0, "b": 1, "c": 0}, {r: rep["error"] for r, rep in reports.items()}
    assert "robot 'b' (this one) was dropped by its team" in reports["b"]["error"]
    assert reports["a"]["status"] == reports["c"]["status"] == "done"


async def test_a_duplicate_robot_id_is_refused_with_exit_2(spec_copy: Path, tmp_path: Path) -> None:
    """A second `bite-agent --robot a` exits 2 saying so; of two b's started together, exactly one does."""
    router, endpoint = await start_router()
    joined = asyncio.Event()
    monitor = Bus(
        "formation",
        "monitor",
        BusConfig(connect=(endpoint,)),
        events=BusEvents(state=lambda s: joined.set() if s.sender == "a" else None),
    )
    await monitor.start(monitor_states=True, token=False)

    def agent(robot: str) -> Awaitable[asyncio.subprocess.Process]:
        args = ["--spec", str(spec_copy), "--robot", robot, "--connect", endpoint]
        return start(sys.executable, "-m", "bite_cli.agent", *args, stderr=asyncio.subprocess.PIPE)

    first = await start_agent(spec_copy, "a", endpoint, tmp_path / "a.json")
    twins: list[asyncio.subprocess.Process] = []
    try:
        async with asyncio.timeout(GUARD):
            await joined.wait()
            second = await agent("a")
            _, err = await second.communicate()
            assert second.returncode == 2 and b"already running" in err
            assert first.returncode is None  # the real a still waits for its team
            twins = list(await asyncio.gather(agent("b"), agent("b")))  # the later claim loses, either order
            waits = [asyncio.ensure_future(t.wait()) for t in twins]
            await asyncio.wait(waits, return_when=asyncio.FIRST_COMPLETED)
        assert sorted(t.returncode for t in twins if t.returncode is not None) == [2]  # one stopped, one runs
    finally:
        for p in [*twins, first]:
            await stop(p)
        await monitor.close()
        await stop(router)
