"""Running a whole team on this machine: an embedded router, one agent per robot.

Every agent is configured by one :class:`~bite.agent.config.AgentConfig` made from the team's template
(:func:`team_config`), with only the robot, the router's endpoints and the robot's own driver
address filled in per robot; in this process each goes through :func:`bite.agent.assembly.open_agent`,
and with ``processes=True`` the very same config goes as JSON to its own ``bite-agent`` OS
process, so an option reaches an agent the same way on both paths.

Each robot runs the driver the spec names for it, else the template's (``bite run --driver``).
Robots whose driver has a *fleet* (:class:`bite.robots.DriverPlugin`) run on simulated robots
of that kind that this run starts: the ``aibo`` driver's is :class:`~bite.robots.aibo.SimFleet`
(one shared world, each robot serving Tekkotsu's protocol on its own loopback address, driven
through the real Tekkotsu adapter). ``kinematic`` robots share one world in this process (each
process simulates its own when agents run as processes). A team may mix drivers. A monitor
session follows the robots' states for the display, and cancellation (Ctrl-C) stops every agent
in order.
"""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import math
import os
import signal
import sys
import tempfile
from collections.abc import Awaitable, Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import msgspec
import structlog

from ..agent.assembly import FactSink, driver_choice, freeze_startup, open_agent, start_pose
from ..agent.config import AgentConfig, AgentReport, agent_config, read_report
from ..agent.teamwatch import find_splits
from ..bus import Bus, BusConfig, BusEvents, RobotState, Router
from ..robots import DriverChoice, Fleet, KinematicWorld, TeamContext, plugin
from ..robots.seam import Service
from ..spec import Team

__all__ = ["TeamReport", "agent_command", "run_team", "team_config"]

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
        """Ground-truth distance ``robot`` walked (mm), from whichever simulated world holds it."""
        for world in (self.world, *self.worlds):
            if world is not None and robot in world.bodies and not world.bodies[robot].ghost:
                path = world.bodies[robot].path
                return sum(math.dist(a, b) for a, b in itertools.pairwise(path))
        return 0.0

    def extra(self, key: str, how: str = "mean") -> float | None:
        """An extras figure combined over robots (mean or max); None when nobody reported it."""
        vals = [r.stats.extras[key] for r in self.reports if key in r.stats.extras]
        if not vals:
            return None
        return max(vals) if how == "max" else sum(vals) / len(vals)

    on_split: str = "fail"  # the spec's settings.on_split
    worlds: list[KinematicWorld] = field(default_factory=list)  # every simulated world, when drivers mix

    @property
    def splits(self) -> list[str]:
        """Decision instances whose members committed different results, with the results."""
        return find_splits({r.robot: r.stats.commits for r in self.reports})

    @property
    def ok(self) -> bool:
        """True when every robot finished its mission (and, unless the spec allows it, no split)."""
        done = bool(self.reports) and all(r.status == "done" for r in self.reports)
        return done and (self.on_split == "warn" or not self.splits)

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


def team_config(team: Team, **fields: Any) -> AgentConfig:
    """The template every agent of ``team`` is configured from (validated; robot filled per robot).

    ``fields`` are :class:`AgentConfig` fields (``bus`` and ``driver`` as dicts or structs); the
    driver defaults to simulated AIBOs, as ``bite run``'s does (robots the spec gives a driver of
    their own keep theirs).
    """
    fields.setdefault("driver", DriverChoice("aibo"))
    return agent_config(spec=team.file, robot=team.robots[0], configuration=team.configuration, **fields)


async def run_team(
    team: Team,
    template: AgentConfig | None = None,
    *,
    processes: bool = False,
    listen: tuple[str, ...] = (),
    fleet: object | None = None,
    on_state: Callable[[RobotState], None] | None = None,
    on_router: Callable[[tuple[str, ...]], Awaitable[None]] | None = None,
    recorder: FactSink | None = None,
    connect: Mapping[str, tuple[str, ...]] | None = None,
    on_world: Callable[[KinematicWorld], None] | None = None,
) -> TeamReport:
    """Run every robot of ``team`` to the end of its mission; cancellation stops them all.

    ``template`` configures every agent (default: :func:`team_config` with no options); each
    robot runs the driver the spec names for it, else the template's, on simulated robots of
    that kind when its driver has a fleet. ``fleet`` is handed to the fleets as their settings
    (for the AIBO's, a :class:`~bite.robots.aibo.FleetConfig`: noise, seed and ports; model, flavor
    and speed come from the template). ``on_router`` is awaited with the router's endpoints once it listens, before any
    robot starts (attach a recorder or a monitor there, so it misses nothing); ``recorder`` also
    gets the facts in-process agents' taskwork sets; ``connect`` gives a robot other endpoints
    than the router's (a link proxy in front of it, as ``bite experiment --link`` does).
    ``on_world`` gets the simulated world the report will hold, before any robot starts, so a run
    that is cancelled can still be drawn (not called when no world is kept: processes that each
    simulate their own).
    """
    template = template or team_config(team)
    speed = template.speed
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
        if on_router is not None:
            await on_router(router.endpoints)
        lease = template.bus.lease_ms
        monitor = Bus(
            team.spec.mission,
            "monitor",
            BusConfig(connect=router.endpoints, lease_ms=lease),
            events=BusEvents(state=watch),
        )
        await monitor.start(monitor_states=True, token=False)
        try:
            bus = msgspec.structs.replace(template.bus, connect=router.endpoints, zenoh_config=None)
            via = connect or {}
            configs = {
                r: msgspec.structs.replace(
                    template, robot=r, bus=msgspec.structs.replace(bus, connect=via.get(r, router.endpoints))
                )
                for r in team.robots
            }
            choices = {r: driver_choice(configs[r], team, default=True) for r in team.robots}
            async with contextlib.AsyncExitStack() as fleets:
                worlds: list[KinematicWorld] = []
                services: list[Service] = []
                for kind in dict.fromkeys(c.kind for c in choices.values()):
                    found = plugin(kind)
                    robots = tuple(r for r in team.robots if choices[r].kind == kind)
                    options = {r: found.validate(choices[r].options) for r in robots}
                    if found.fleet is None:
                        for r in robots:
                            configs[r] = msgspec.structs.replace(configs[r], driver=choices[r])
                        continue
                    workdir = Path(fleets.enter_context(tempfile.TemporaryDirectory(prefix=f"bite-{kind}-")))
                    context = TeamContext(
                        robots=robots,
                        poses={r: start_pose(team, r) for r in robots},
                        attributes=team.attributes(),
                        speed=speed,
                        options=options,
                        workdir=workdir,
                        settings=fleet,
                    )
                    sims: Fleet = await fleets.enter_async_context(found.fleet(context))
                    if sims.world is not None:
                        worlds.append(sims.world)
                    services.extend(sims.services)
                    for r in robots:
                        simulated = DriverChoice(kind, msgspec.to_builtins(sims.options(r)))
                        configs[r] = msgspec.structs.replace(configs[r], driver=simulated)
                kinematic = [r for r in team.robots if choices[r].kind == "kinematic"]
                world = KinematicWorld(speed=speed)
                if kinematic and not processes:
                    services.append(world.run)
                    worlds.append(world)
                if on_world is not None and worlds:  # the world the report will hold
                    on_world(worlds[0])
                if processes:
                    reports = await _run_processes(team, configs, services)
                else:
                    reports = await _run_in_process(team, configs, world, recorder, services)
        finally:
            await monitor.close()
    return TeamReport(
        team.configuration,
        reports,
        loop.time() - t0,
        speed,
        worlds[0] if worlds else None,
        switches,
        team.spec.settings.on_split,
        worlds,
    )


async def _run_in_process(
    team: Team,
    configs: dict[str, AgentConfig],
    world: KinematicWorld,
    recorder: FactSink | None,
    services: list[Service],
) -> list[AgentReport]:
    # one zenoh session for the agents of this process (those with the same endpoints): their
    # traffic to each other stays in Python (a per-robot TLS certificate keeps its own session)
    configs = {
        r: msgspec.structs.replace(c, bus=msgspec.structs.replace(c.bus, share_session=True))
        for r, c in configs.items()
    }
    async with contextlib.AsyncExitStack() as stack:
        agents = [
            await stack.enter_async_context(open_agent(configs[r], team, world=world, recorder=recorder))
            for r in team.robots
        ]
        freeze_startup()
        async with asyncio.TaskGroup() as tg:
            tickers = [tg.create_task(s(), name="fleet") for s in services]
            try:
                runs = [tg.create_task(a.run(), name=f"agent:{a.robot}") for a in agents]
                return [await r for r in runs]
            finally:
                for t in tickers:
                    t.cancel()
    raise AssertionError("unreachable")  # pragma: no cover


def agent_command(config: AgentConfig, report: Path) -> list[str]:
    """The ``bite-agent`` command line that runs ``config`` and writes its report to ``report``.

    ``-P``: the folder the team was started from is not put on the agent's import path, so a
    ``bite/`` folder there (a clone beside the spec) cannot stand in for the installed package.
    """
    cmd = [sys.executable, "-P", "-m", "bite_cli.agent"]
    return [*cmd, "--config-json", config.to_json().decode(), "--report", str(report)]


async def _run_processes(team: Team, configs: dict[str, AgentConfig], services: list[Service]) -> list[AgentReport]:
    settings = team.spec.settings
    bound = settings.join_timeout + settings.mission_timeout + 30
    codes: dict[str, int] = {}
    with tempfile.TemporaryDirectory(prefix="bite-") as tmp:
        files = {r: Path(tmp) / f"{r}.json" for r in team.robots}
        procs = {}
        env = {**os.environ, "PYTHONUNBUFFERED": "1"}
        try:
            for robot in team.robots:
                cmd = agent_command(configs[robot], files[robot])
                procs[robot] = await asyncio.create_subprocess_exec(*cmd, env=env, start_new_session=True)
            async with asyncio.TaskGroup() as tg:
                tickers = [tg.create_task(s(), name="fleet") for s in services]
                try:
                    async with asyncio.timeout(bound):
                        codes = {r: await p.wait() for r, p in procs.items()}
                finally:
                    for t in tickers:
                        t.cancel()
        finally:
            await _stop_all(procs)
        return [read_report(files[r], r, codes.get(r)) for r in team.robots]


async def _stop_all(procs: dict[str, asyncio.subprocess.Process]) -> None:
    """SIGINT every agent still running, then SIGKILL what is left after a grace."""
    alive = [p for p in procs.values() if p.returncode is None]
    for p in alive:
        with contextlib.suppress(ProcessLookupError):
            p.send_signal(signal.SIGINT)
    if not alive:
        return
    try:
        async with asyncio.timeout(STOP_GRACE):
            await asyncio.gather(*(p.wait() for p in alive))
    except TimeoutError:
        for p in alive:
            if p.returncode is None:
                p.kill()
        async with asyncio.timeout(STOP_GRACE):
            await asyncio.gather(*(p.wait() for p in alive))
