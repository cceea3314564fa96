"""The one place an agent is assembled, from one :class:`~bite.agent.config.AgentConfig`.

:func:`open_agent` builds, in dependency order and with nothing patched afterwards: the robot
driver (:func:`make_driver`, the only place a driver is built: the plugin the config or the spec
names, :mod:`bite.robots.seam`; or a ready driver handed in), the bus, the fact store, the
kernel's inbox, the world model (posting into that inbox), the telemetry observer, the team
watch, and the kernel's :class:`~bite.kernel.Control` (linked to the world model), and yields the
:class:`~bite.agent.lifecycle.Agent`. ``bite-agent``, an in-process team and a team of processes all come
through here.

A kinematic robot runs in the team's shared world when one is given (an in-process team);
otherwise the agent simulates a world of its own, places its teammates at their start poses and
then where their published states say, and ticks that world as one of its services.

With ``record`` in the config the agent records what it sees of the mission (every message,
state, decision and membership change, through its own read-only tap) and the facts its taskwork
sets, into an MCAP file (:mod:`bite.record`); a team run passes one shared ``recorder`` instead.
"""

from __future__ import annotations

import contextlib
import gc
import math
from collections.abc import AsyncIterator, Mapping
from contextlib import AsyncExitStack, asynccontextmanager
from typing import TYPE_CHECKING, Protocol

import structlog

from ..bus import Alarms, Bus, BusEvents, Inform, RobotState
from ..errors import BiteError, ConfigError
from ..kernel import Control, Frame, Inbox, Value
from ..robots import Driver, DriverChoice, DriverContext, KinematicWorld, plugin
from ..spec import Team, load_team
from ..taskwork import TaskContext, TaskworkFactory
from ..worldmodel import FactDecl, FactStore, WorldModel
from .config import AgentConfig
from .lifecycle import Agent, Service
from .teamwatch import TeamWatch, spec_fingerprint
from .telemetry import Telemetry

if TYPE_CHECKING:
    from ..record import Recorder

__all__ = ["FactSink", "driver_choice", "freeze_startup", "make_driver", "open_agent", "start_pose"]

_log = structlog.get_logger("bite.agent")


class FactSink(Protocol):
    """Where fact changes are recorded (a :class:`bite.record.Recorder`)."""

    def fact(self, robot: str, name: str, value: Value, t: float | None = None) -> None:
        """Note that ``robot`` set fact ``name`` to ``value``."""


def start_pose(team: Team, robot: str) -> tuple[float, float, float]:
    """The robot's start pose from the spec (mm, mm, rad), or a line abreast by default."""
    spec = {r.id: r for r in team.spec.robots}[robot]
    if spec.start is not None:
        x, y, deg = spec.start
        return x, y, math.radians(deg)
    i = team.robots.index(robot)
    return 0.0, 600.0 * i, 0.0


def driver_choice(cfg: AgentConfig, team: Team, *, default: bool = False) -> DriverChoice:
    """The driver ``cfg.robot`` runs: the spec's for this robot, with the config's options on top
    when both name the same driver; the config's when the spec names none; else ``kinematic``.

    A config naming another driver than the spec does for this robot is refused (ConfigError),
    unless the config's is only the ``default`` for robots that name none (``bite run --driver``).
    """
    named = team.driver_for(cfg.robot)
    if cfg.driver is None:
        return named or DriverChoice("kinematic")
    if named is None:
        return cfg.driver
    if named.kind != cfg.driver.kind and default:
        return named
    if named.kind != cfg.driver.kind:
        raise ConfigError(
            f"robot {cfg.robot} is a {named.kind} robot in {team.file}, not {cfg.driver.kind}"
            f" (leave out --driver, or give --driver {named.kind}) - at `$.driver.kind`"
        )
    return named.merged(cfg.driver)


def make_driver(
    cfg: AgentConfig, team: Team, world: KinematicWorld | None = None
) -> tuple[Driver, KinematicWorld | None, list[Service]]:
    """The robot driver of ``cfg`` (built by its plugin), the world to place teammates into (if the
    agent owns one), and the services the driver needs running (a world's ticker)."""
    choice = driver_choice(cfg, team)
    found = plugin(choice.kind)
    options = found.validate(choice.options)
    attributes = team.attributes()
    ctx = DriverContext(
        robot=cfg.robot,
        robots=tuple(team.robots),
        pose=start_pose(team, cfg.robot),
        speed=cfg.speed,
        attributes=attributes,
        poses={r: start_pose(team, r) for r in team.robots},
        world=world if choice.kind == "kinematic" else None,
    )
    built = found.build(options, ctx)
    return built.driver, built.world, list(built.services)


@asynccontextmanager
async def open_agent(
    cfg: AgentConfig,
    team: Team | None = None,
    *,
    world: KinematicWorld | None = None,
    recorder: FactSink | None = None,
    driver: Driver | None = None,
) -> AsyncIterator[Agent]:
    """Build the agent of ``cfg`` (loading its spec unless ``team`` is given) and close it after.

    ``driver``: a ready robot driver to use instead of the one ``cfg`` names (as httpx's clients
    take ``transport=``): a test or a script needs no registry for its own robot. Raises
    :class:`~bite.errors.SpecError` for a bad spec and :class:`ConfigError` for a config that does
    not fit it (or a recording that cannot be written), before anything is started.
    """
    team = team or load_team(cfg.spec, cfg.configuration)
    problems = cfg.problems(team.robots)
    if problems:
        raise ConfigError("; ".join(problems))
    if driver is None:
        driver_choice(cfg, team)  # a config naming another driver than the spec is refused now
    async with AsyncExitStack() as stack:
        recording: Service | None = None
        if cfg.record and recorder is None:
            recorder = stack.enter_context(_recorder(cfg, team))
            rec = recorder

            async def record() -> None:
                await rec.record_tap(cfg.bus.bus_config())

            recording = record  # from before the join until after this robot's final state
        yield await stack.enter_async_context(_assemble(cfg, team, world, recorder, recording, driver))


def _recorder(cfg: AgentConfig, team: Team) -> Recorder:
    from ..errors import RecordError
    from ..record import Recorder

    assert cfg.record is not None
    try:
        return Recorder(cfg.record, mission=team.spec.mission).open()
    except RecordError as exc:
        raise ConfigError(str(exc)) from None


@asynccontextmanager
async def _assemble(
    cfg: AgentConfig,
    team: Team,
    world: KinematicWorld | None,
    recorder: FactSink | None,
    recording: Service | None,
    ready: Driver | None,
) -> AsyncIterator[Agent]:
    robot = cfg.robot
    services: list[Service]
    if ready is not None:
        driver, own_world, services = ready, None, []
    else:
        driver, own_world, services = make_driver(cfg, team, world)

    def on_state(state: RobotState) -> None:
        watch.on_state(state)
        if own_world is not None and state.sender != robot and len(state.pose) == 3:
            if all(math.isfinite(v) for v in state.pose):
                own_world.place(state.sender, *state.pose)

    def heard(subteam: str, msg: Inform) -> None:
        wm.offer(msg.facts, msg.sender)

    # what the bus tells this agent: the watch and the world model are made below, before it starts
    events = BusEvents(
        inform=heard,
        alarm=lambda message: alarms.heard(message),
        state=on_state,
        mark=lambda teammate, kind, value: watch.on_mark(teammate, kind, value),
        commits=lambda message: watch.on_commits(message),
        duplicate=lambda earlier: watch.duplicate(earlier),
        cut_off=lambda on: watch.cut(on),
        vanish=lambda teammate: watch.vanished(teammate),
        link_lost=lambda: watch.link_lost(),
    )
    bus = Bus(team.spec.mission, robot, cfg.bus.bus_config(), events=events)
    hierarchy = team.hierarchy()
    store = FactStore({n: FactDecl(f.type, f.initial, f.merge) for n, f in team.spec.facts.items()})
    inbox = Inbox()

    def inform(subteam: str, msg: Inform) -> None:
        # Algorithm 3's helpful informs go at low priority, behind the obligatory ones
        bus.inform(subteam, msg, priority="low" if msg.reason.startswith("helpful") else "high")

    wm = WorldModel(
        team.graph,
        store,
        robot,
        post=inbox.post,
        inform=inform,
        mode=cfg.inform,
        links=hierarchy.links,
        team_of=hierarchy.members,
    )
    reported = frozenset(n for n, f in team.spec.facts.items() if f.report and f.type == "number")

    def where() -> str:
        return " > ".join(telemetry.stack_names) or "-"

    def lost(teammate: str) -> None:
        if not control.reallocate(teammate):
            _log.warning("reallocation_dropped", lost=teammate)

    def rejoined(teammate: str) -> None:  # a robot this one dropped is back: tell it now
        if telemetry.running:
            with contextlib.suppress(BiteError):
                telemetry.publish("running", wide=True)  # to the whole team: it may be in no subteam of ours

    settings = team.spec.settings
    fingerprint = spec_fingerprint(team, cfg.bus.lease_ms)  # compared with every teammate's at join
    watch = TeamWatch(
        robot,
        team.robots,
        bus,
        policy=settings.on_member_lost,
        where=where,
        on_lost=lost,
        outage=settings.router_outage,
        lease=cfg.bus.lease_ms / 1000,
        on_rejoin=rejoined,
        fingerprint=fingerprint,
        stall=settings.stall_timeout,
        stack=lambda: telemetry.stack_names,
        pose=lambda: (driver.latest.x, driver.latest.y),
    )
    telemetry = Telemetry(
        robot,
        bus,
        driver,
        reported=reported,
        state_rate=cfg.state_rate,
        health_file=cfg.health_file,
        on_commit=watch.committed,
        dropped=lambda: watch.dropped,
    )
    attributes = team.attributes()

    def set_facts(facts: Mapping[str, Value]) -> None:
        telemetry.sample(facts)
        if recorder is not None:
            for name, value in facts.items():
                recorder.fact(robot, name, value)
        if not wm.offer(facts):
            _log.warning("facts_dropped", facts=sorted(facts), dropped=wm.dropped)

    def context(frame: Frame) -> TaskContext:
        return TaskContext(
            me=robot,
            behavior=frame.name,
            robot=driver,
            params=frame.behavior.params,
            facts=store.view,
            set_facts=set_facts,
            who=hierarchy.who,
            attributes=attributes,
        )

    alarms = Alarms(bus, ack_timeout=settings.alarm_ack_timeout)  # interrupts (bite.bus.alarms)
    telemetry.alarms = alarms
    control = Control(
        team.graph,
        hierarchy,
        robot,
        resolve=team.library,
        atomic=TaskworkFactory(context),
        channels=bus,
        conditions=wm,
        inbox=inbox,
        observer=telemetry,
        alive=bus.alive,
        attributes=attributes,
        facts=store.view,
        alarms=alarms,
    )
    alarms.deliver = control.alarm

    agent = Agent(
        cfg,
        team,
        bus=bus,
        driver=driver,
        world_model=wm,
        control=control,
        telemetry=telemetry,
        watch=watch,
        services=services,
        recording=recording,
    )
    try:
        yield agent
    finally:
        await agent.close()


def freeze_startup() -> None:
    """Once the agents of this process are built: collect, then move everything that exists into
    the collector's permanent generation (``gc.freeze``).

    What was made to start (modules, the spec, graphs, sessions, the agents themselves) lives as
    long as the process, yet every full collection during the mission would walk it again, a
    pause that lands on whatever decision is running. Frozen, a collection walks only what the
    mission made since. (50 agents in one process: SF8's p99 went from about 40 to 23-33 ms.)
    """
    gc.collect()
    gc.freeze()
