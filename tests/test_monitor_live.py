"""A team run with its monitor beside it (bite run --monitor), and the bite monitor command."""

from __future__ import annotations

import asyncio
import json
import signal
import socket
import sys
import urllib.request
from collections.abc import Coroutine
from pathlib import Path
from typing import Any

import aiohttp
import pytest
from typer.testing import CliRunner

from bite.bus import free_port
from bite.monitor import MonitorError, MonitorState, monitored
from bite.spec import load_team
from bite.team.runner import TeamReport, run_team, team_config
from bite_cli.main import app

from conftest import FORMATION

GUARD = 60.0  # hang guard, not a performance bound


@pytest.mark.slow
async def test_monitored_run_shows_every_decision_agreed() -> None:
    """A whole kinematic run under monitored(): the report is returned and the view holds all seven decisions."""
    team = load_team(FORMATION)
    endpoints = (f"tcp/127.0.0.1:{free_port()}",)
    state = MonitorState(team)
    urls: list[str] = []

    def run() -> Coroutine[Any, Any, TeamReport]:
        return run_team(team, team_config(team, speed=20.0, driver={"kind": "kinematic"}), listen=endpoints)

    async with asyncio.timeout(GUARD):
        report = await monitored(team, run, endpoints, port=0, ready=urls.append, state=state)
    assert report.ok and urls[0].startswith("http://127.0.0.1:")
    decisions = state.snapshot()["decisions"]
    assert len(decisions) == 7 and all(d["agreed"] for d in decisions), [d["instance"] for d in decisions]
    assert {d["protocol"] for d in decisions} == {"SF1", "SF2", "S3"}
    assert {r.id: r.status for r in state.robots.values()} == {"a": "done", "b": "done", "c": "done"}


async def test_a_taken_port_stops_everything_before_the_run() -> None:
    """monitored() raises MonitorError naming the port, and never starts the run."""
    team = load_team(FORMATION)
    started: list[bool] = []

    async def run() -> None:
        started.append(True)

    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        with pytest.raises(MonitorError, match=f"cannot listen on 127.0.0.1:{port}"):
            await monitored(team, run, ("tcp/127.0.0.1:1",), port=port)
    assert started == []


def test_bite_monitor_refuses_missing_arguments() -> None:
    """Without a mission (no --spec, no --mission) or without a router to connect to: exit 2, saying which."""
    runner = CliRunner()
    r = runner.invoke(app, ["monitor", "--connect", "tcp/127.0.0.1:7447"])
    assert r.exit_code == 2 and "--spec SPEC" in r.output
    r = runner.invoke(app, ["monitor", "--spec", str(FORMATION)])
    assert r.exit_code == 2 and "--connect ENDPOINT" in r.output


async def test_bite_monitor_serves_the_mission_until_ctrl_c(router: tuple[str, ...]) -> None:
    """bite monitor connects to a router, prints its URL, serves /state.json, and exits 130 on SIGINT."""
    port = free_port()
    cmd = [sys.executable, "-m", "bite_cli.main", "monitor", "--connect", router[0], "--spec", str(FORMATION)]
    proc = await asyncio.create_subprocess_exec(
        *cmd, "--port", str(port), stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.PIPE
    )
    try:
        assert proc.stdout is not None
        line = (await asyncio.wait_for(proc.stdout.readline(), 30)).decode()
        assert f"monitor of mission formation on http://127.0.0.1:{port}/" in line
        body = await asyncio.to_thread(
            lambda: urllib.request.urlopen(f"http://127.0.0.1:{port}/state.json", timeout=10).read()
        )
        snap = json.loads(body)
        assert snap["mission"] == "formation" and [r["id"] for r in snap["robots"]] == ["a", "b", "c"]
        proc.send_signal(signal.SIGINT)
        assert await asyncio.wait_for(proc.wait(), 30) == 130
    finally:
        if proc.returncode is None:
            proc.kill()
            await proc.wait()


async def test_no_router_is_reported_with_its_endpoint() -> None:
    """With no router at the endpoint, the tap gives up after its wait and names the endpoint."""
    from bite.bus import BusConfig
    from bite.errors import PeerLostError
    from bite.monitor import tap_events

    endpoint = f"tcp/127.0.0.1:{free_port()}"

    async def drain() -> None:
        async with asyncio.timeout(GUARD):
            async for _ in tap_events("formation", BusConfig(connect=(endpoint,)), wait=0.5):
                pass

    with pytest.raises(PeerLostError, match=f"reached no router at {endpoint} within 0.5 s") as info:
        await drain()
    assert ".rs:" not in str(info.value)


@pytest.mark.slow
async def test_a_kept_monitor_page_does_not_hold_back_the_missions_result(tmp_path: Path) -> None:
    """bite run --monitor --monitor-keep: the summary and --json come when the mission ends, the
    page stays up showing the mission ended (state.json: ended), and Ctrl-C, which closes it,
    exits with the mission's result (0), not 130."""
    out = tmp_path / "run.json"
    cmd = [sys.executable, "-m", "bite_cli.main", "run", str(FORMATION), "--driver", "kinematic", "--speed", "20"]
    cmd += ["--monitor", "--monitor-port", "0", "--monitor-keep", "--json", str(out)]
    proc = await asyncio.create_subprocess_exec(*cmd, stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.PIPE)
    try:
        assert proc.stderr is not None and proc.stdout is not None
        url = ""
        async with asyncio.timeout(GUARD):
            while b"the monitor page stays up until Ctrl-C" not in (line := await proc.stderr.readline()):
                assert line, "bite run ended without saying the page stays up"
                if line.startswith(b"monitor on "):
                    url = line.decode().split()[-1]
        assert json.loads(out.read_text())["ok"] is True  # written before the page closed
        async with aiohttp.ClientSession() as http, http.get(f"{url.rstrip('/')}/state.json") as page:
            assert (await page.json())["ended"] is True
        assert proc.returncode is None  # the page is still up
        proc.send_signal(signal.SIGINT)
        stdout = (await asyncio.wait_for(proc.stdout.read(), 30)).decode()
        assert await asyncio.wait_for(proc.wait(), 30) == 0
        assert "result              completed" in stdout and f"summary written to {out}" in stdout
    finally:
        if proc.returncode is None:
            proc.kill()
            await proc.wait()


def test_outputs_a_run_cannot_write_are_refused_before_it(tmp_path: Path) -> None:
    """A picture format matplotlib would refuse at the end, or --monitor-keep without a monitor:
    exit 2 before any robot moves, each problem named."""
    r = CliRunner().invoke(
        app, ["run", str(FORMATION), "--driver", "kinematic", "--plot", str(tmp_path / "p.txt"), "--monitor-keep"]
    )
    assert r.exit_code == 2, r.output
    assert "--plot" in r.output and "not .txt" in r.output and "give --monitor too" in r.output
    r = CliRunner().invoke(
        app, ["run", str(FORMATION), "--driver", "kinematic", "--processes", "--plot", str(tmp_path / "p.png")]
    )
    assert r.exit_code == 2 and "each agent simulates its own" in " ".join(r.output.split()), r.output


def test_a_plot_without_a_suffix_is_named_as_written() -> None:
    """matplotlib writes a PNG for a name without a suffix; the name reported is that file's."""
    from bite.team.plot import plot_file

    assert plot_file("out/run") == ("out/run.png", "")
    assert plot_file("run.SVG") == ("run.SVG", "")
    assert plot_file("run.txt")[1].endswith("not .txt")
