"""Running a whole team on this machine: an embedded router, one agent per robot.

By default every agent runs in this process, each with its own Zenoh session (a client of the
router), the robots sharing one kinematic world. With ``processes=True`` every agent is its own
OS process (``bite-agent``), each simulating its robot in a world of its own where teammates are
ghosts placed from what they publish. Either way a monitor session follows the robots' states
for the display, and cancellation (Ctrl-C) stops every agent in order.
"""

from __future__ import annotations

import asyncio
import json
import os
import signal
import sys
import tempfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import msgspec
import structlog

from .agent import Agent, AgentReport, start_pose
from .bus import Bus, BusConfig, RobotState, Router, Stats
from .robots import KinematicWorld
from .spec import Team

__all__ = ["TeamReport", "run_team"]

_log = structlog.get_logger("bite.team")
STOP_GRACE = 5.0


@dataclass
class TeamReport:
    """How the team's run ended."""

    configuration: str | None
    reports: list[AgentReport]
    wall_s: float
    speed: float = 1.0  # robot (simulated) seconds per wall-clock second

    @property
    def ok(self) -> bool:
        """True when every robot finished its mission."""
        return bool(self.reports) and all(r.status == "done" for r in self.reports)

    @property
    def task_s(self) -> float:
        """The team's task time in wall-clock seconds: the slowest robot's mission time."""
        return max((r.stats.task_s for r in self.reports), default=0.0)

    @property
    def robot_task_s(self) -> float:
        """The team's task time in the robots' own (simulated) seconds."""
        return self.task_s * self.speed

    def total(self, field: str) -> float:
        """``field`` of Stats summed over robots."""
        return float(sum(getattr(r.stats, field) for r in self.reports))

    def kinds(self) -> dict[str, int]:
        """Coordination messages sent by the team, by message type."""
        out: dict[str, int] = {}
        for r in self.reports:
            for k, n in r.stats.by_kind.items():
                out[k] = out.get(k, 0) + n
        return dict(sorted(out.items()))

    def mean(self, field: str) -> float:
        """``field`` of Stats averaged over robots."""
        return self.total(field) / len(self.reports) if self.reports else 0.0


async def run_team(
    team: Team,
    *,
    processes: bool = False,
    speed: float = 1.0,
    on_state: Callable[[RobotState], None] | None = None,
    listen: tuple[str, ...] = (),
    lease_ms: int = 2000,
    agent_log_level: str = "warning",
) -> TeamReport:
    """Run every robot of ``team`` to the end of its mission; cancellation stops them all."""
    loop = asyncio.get_running_loop()
    t0 = loop.time()
    async with Router(listen) as router:
        monitor = Bus(team.spec.mission, "monitor", BusConfig(connect=router.endpoints, lease_ms=lease_ms))
        await monitor.start(monitor_states=True, token=False)
        monitor.on_state = on_state
        try:
            if processes:
                reports = await _run_processes(team, router.endpoints, speed, lease_ms, agent_log_level)
            else:
                reports = await _run_in_process(team, router.endpoints, speed, lease_ms)
        finally:
            await monitor.close()
    return TeamReport(team.configuration, reports, loop.time() - t0, speed)


async def _run_in_process(team: Team, endpoints: tuple[str, ...], speed: float, lease_ms: int) -> list[AgentReport]:
    world = KinematicWorld(speed=speed)
    agents = []
    for robot in team.robots:
        driver = world.add(robot, *start_pose(team, robot))
        bus = Bus(team.spec.mission, robot, BusConfig(connect=endpoints, lease_ms=lease_ms))
        agents.append(Agent(team, robot, bus, driver))
    async with asyncio.TaskGroup() as tg:
        ticker = tg.create_task(world.run(), name="world")
        try:
            runs = [tg.create_task(a.run(), name=f"agent:{a.robot}") for a in agents]
            done = [await r for r in runs]
        finally:
            ticker.cancel()
    return done


def agent_command(
    team: Team, robot: str, endpoints: tuple[str, ...], speed: float, lease_ms: int, report: Path, log_level: str
) -> list[str]:
    """The ``bite-agent`` command line of one robot."""
    cmd = [sys.executable, "-m", "bite_cli.agent", "--spec", team.file, "--robot", robot, "--speed", str(speed)]
    for ep in endpoints:
        cmd += ["--connect", ep]
    if team.configuration:
        cmd += ["--config", team.configuration]
    cmd += ["--lease-ms", str(lease_ms), "--report", str(report), "--log-level", log_level]
    return cmd


async def _run_processes(
    team: Team, endpoints: tuple[str, ...], speed: float, lease_ms: int, log_level: str
) -> list[AgentReport]:
    settings = team.spec.settings
    bound = settings.join_timeout + settings.mission_timeout + 30
    with tempfile.TemporaryDirectory(prefix="bite-") as tmp:
        files = {r: Path(tmp) / f"{r}.json" for r in team.robots}
        procs = {}
        env = {**os.environ, "PYTHONUNBUFFERED": "1"}
        try:
            for robot in team.robots:
                cmd = agent_command(team, robot, endpoints, speed, lease_ms, files[robot], log_level)
                procs[robot] = await asyncio.create_subprocess_exec(*cmd, env=env, start_new_session=True)
            async with asyncio.timeout(bound):
                codes = {r: await p.wait() for r, p in procs.items()}
        finally:
            await _stop_all(procs)
        return [_read_report(r, files[r], codes.get(r)) for r in team.robots]


async def _stop_all(procs: dict[str, asyncio.subprocess.Process]) -> None:
    """SIGINT every agent still running, then SIGKILL what is left after a grace."""
    alive = [p for p in procs.values() if p.returncode is None]
    for p in alive:
        try:
            p.send_signal(signal.SIGINT)
        except ProcessLookupError:
            pass
    if not alive:
        return
    try:
        await asyncio.wait_for(asyncio.gather(*(p.wait() for p in alive)), STOP_GRACE)
    except TimeoutError:
        for p in alive:
            if p.returncode is None:
                p.kill()
        await asyncio.wait_for(asyncio.gather(*(p.wait() for p in alive)), STOP_GRACE)


def _read_report(robot: str, path: Path, code: int | None) -> AgentReport:
    try:
        data = json.loads(path.read_text())
        return AgentReport(robot, data["status"], data.get("error", ""), msgspec.convert(data["stats"], Stats))
    except (OSError, ValueError, KeyError, msgspec.ValidationError):
        return AgentReport(robot, "failed", f"agent process exited with code {code} and no report")
