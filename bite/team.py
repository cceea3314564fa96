"""Running a whole team on this machine: an embedded router, one agent per robot.

By default the robots are simulated AIBOs (:class:`~bite.robots.aibo.SimFleet`: one shared world,
each robot serving Tekkotsu's protocol on its own loopback address) driven through the real
Tekkotsu adapter; ``driver="kinematic"`` uses the plain kinematic robot instead. Every agent runs
in this process, each with its own Zenoh session (a client of the router), or with
``processes=True`` in its own OS process (``bite-agent``). A monitor session follows the robots'
states for the display, and cancellation (Ctrl-C) stops every agent in order.
"""

from __future__ import annotations

import asyncio
import itertools
import json
import math
import os
import signal
import sys
import tempfile
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import msgspec
import structlog

from .agent import Agent, AgentReport, start_pose
from .bus import Bus, BusConfig, RobotState, Router, Stats
from .robots import Driver, KinematicWorld
from .robots.aibo import AiboDriver, FleetConfig, SimFleet, free_block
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
    world: KinematicWorld | None = None  # the simulated world, for distances and plots
    switches: list[tuple[float, str, tuple[float, float]]] = field(default_factory=list)  # (t, robot, xy)

    def distance(self, robot: str) -> float:
        """Ground-truth distance ``robot`` walked (mm)."""
        if self.world is None or robot not in self.world.bodies:
            return 0.0
        path = self.world.bodies[robot].path
        return sum(math.dist(a, b) for a, b in itertools.pairwise(path))

    def extra(self, key: str, how: str = "mean") -> float | None:
        """An extras figure combined over robots (mean or max); None when nobody reported it."""
        vals = [r.stats.extras[key] for r in self.reports if key in r.stats.extras]
        if not vals:
            return None
        return max(vals) if how == "max" else sum(vals) / len(vals)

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
    driver: str = "aibo",
    fleet: FleetConfig | None = None,
    inform: str = "focused",
) -> TeamReport:
    """Run every robot of ``team`` to the end of its mission; cancellation stops them all."""
    loop = asyncio.get_running_loop()
    t0 = loop.time()
    switches: list[tuple[float, str, tuple[float, float]]] = []
    phase: dict[str, str] = {}

    def watch(state: RobotState) -> None:
        top = state.stack[0] if state.stack else ""
        before = phase.get(state.sender, top)
        if top and before not in (top, team.graph.start) and len(state.pose) == 3:
            switches.append((loop.time() - t0, state.sender, (state.pose[0], state.pose[1])))
        if top:
            phase[state.sender] = top
        if on_state is not None:
            on_state(state)

    async with Router(listen) as router:
        monitor = Bus(team.spec.mission, "monitor", BusConfig(connect=router.endpoints, lease_ms=lease_ms))
        await monitor.start(monitor_states=True, token=False)
        monitor.on_state = watch
        sims: SimFleet | None = None
        try:
            if driver == "aibo":
                base = fleet or FleetConfig()
                config = FleetConfig(
                    **{**base.__dict__, "speed": speed, "block": free_block(base.ports, len(team.robots), base.block)}
                )
                colors = {r: a.get("color") for r, a in team.attributes().items()}  # camera markers
                sims = SimFleet([(r, start_pose(team, r)) for r in team.robots], config, colors)
                await sims.start()
            elif driver != "kinematic":
                raise ValueError(f"unknown driver {driver!r} (aibo or kinematic)")
            if processes:
                reports, world = await _run_processes(team, router.endpoints, speed, lease_ms, agent_log_level, sims)
            else:
                reports, world = await _run_in_process(team, router.endpoints, speed, lease_ms, sims, inform)
        finally:
            if sims is not None:
                await sims.close()
            await monitor.close()
    return TeamReport(team.configuration, reports, loop.time() - t0, speed, world, switches)


async def _run_in_process(
    team: Team, endpoints: tuple[str, ...], speed: float, lease_ms: int, sims: SimFleet | None, inform: str
) -> tuple[list[AgentReport], KinematicWorld]:
    world = sims.world if sims is not None else KinematicWorld(speed=speed)
    agents = []
    for robot in team.robots:
        pose = start_pose(team, robot)
        if sims is not None:
            c = sims.config
            driver: Driver = AiboDriver(
                robot, sims.host(robot), model=c.model, flavor=c.flavor, ports=c.ports, speed=speed, pose=pose,
                perception=c.perception, markers=sims.markers,
            )  # fmt: skip
        else:
            driver = world.add(robot, *pose)
        bus = Bus(team.spec.mission, robot, BusConfig(connect=endpoints, lease_ms=lease_ms))
        agents.append(Agent(team, robot, bus, driver, inform=inform))
    async with asyncio.TaskGroup() as tg:
        ticker = tg.create_task(world.run(), name="world")
        try:
            runs = [tg.create_task(a.run(), name=f"agent:{a.robot}") for a in agents]
            done = [await r for r in runs]
        finally:
            ticker.cancel()
    return done, world


def agent_command(
    team: Team,
    robot: str,
    endpoints: tuple[str, ...],
    speed: float,
    lease_ms: int,
    report: Path,
    log_level: str,
    sims: SimFleet | None = None,
) -> list[str]:
    """The ``bite-agent`` command line of one robot."""
    cmd = [sys.executable, "-m", "bite_cli.agent", "--spec", team.file, "--robot", robot, "--speed", str(speed)]
    if sims is not None:
        c = sims.config
        offset = c.ports.controller - 10020
        cmd += ["--driver", "aibo", "--aibo-host", sims.host(robot), "--aibo-model", c.model, "--aibo-flavor", c.flavor]
        cmd += ["--port-offset", str(offset), "--perception", c.perception]
    for ep in endpoints:
        cmd += ["--connect", ep]
    if team.configuration:
        cmd += ["--config", team.configuration]
    cmd += ["--lease-ms", str(lease_ms), "--report", str(report), "--log-level", log_level]
    return cmd


async def _run_processes(
    team: Team, endpoints: tuple[str, ...], speed: float, lease_ms: int, log_level: str, sims: SimFleet | None
) -> tuple[list[AgentReport], KinematicWorld | None]:
    settings = team.spec.settings
    bound = settings.join_timeout + settings.mission_timeout + 30
    with tempfile.TemporaryDirectory(prefix="bite-") as tmp:
        files = {r: Path(tmp) / f"{r}.json" for r in team.robots}
        procs = {}
        env = {**os.environ, "PYTHONUNBUFFERED": "1"}
        try:
            for robot in team.robots:
                cmd = agent_command(team, robot, endpoints, speed, lease_ms, files[robot], log_level, sims)
                procs[robot] = await asyncio.create_subprocess_exec(*cmd, env=env, start_new_session=True)
            async with asyncio.TaskGroup() as tg:
                ticker = tg.create_task(sims.world.run()) if sims is not None else None
                try:
                    async with asyncio.timeout(bound):
                        codes = {r: await p.wait() for r, p in procs.items()}
                finally:
                    if ticker is not None:
                        ticker.cancel()
        finally:
            await _stop_all(procs)
        return [_read_report(r, files[r], codes.get(r)) for r in team.robots], sims.world if sims else None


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
