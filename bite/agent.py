"""One robot's agent: the kernel and the world model beside it, on the bus, driving a robot.

Inside :meth:`Agent.run`, under one TaskGroup: the world model, the sensor pump, the state
publisher and the membership watch run while the kernel runs Algorithm 1. The agent first waits
until every robot of the spec is alive (``settings.join_timeout``), and ends when the kernel's stack
is empty.

Failure bounds: a teammate that vanishes without saying it is done is noticed by liveliness at
once when its process dies, or after the lease (2 s) when it freezes; after a grace of
``LOSS_GRACE`` (its "done" may still be on the way) the mission aborts with PeerLostError, or goes
on if the spec says ``on_member_lost: continue``. The whole mission is bounded by
``settings.mission_timeout``.

Shutdown is ordered and bounded whatever the cause (done, error, Ctrl-C): stop the running
behavior, stop the robot, publish the final state, linger briefly so it leaves, close the bus.
"""

from __future__ import annotations

import asyncio
import contextlib
import importlib
import math
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import structlog

from .bus import Bus, DecisionRecord, Inform, RobotState, Stats
from .errors import BiteError, PeerLostError
from .kernel import (
    AllocateResult,
    Atomic,
    Control,
    DecideResult,
    Frame,
    GraphRun,
    InteractionContext,
    Observer,
    TerminateResult,
    Value,
)
from .robots import Driver, KinematicWorld
from .spec import Team
from .taskwork import Idle, TaskContext, Taskwork, TaskworkRunner
from .worldmodel import FactDecl, FactStore, WorldModel

__all__ = ["Agent", "AgentReport"]

LOSS_GRACE = 0.5
LINGER = 0.2
SENSOR_FACTS = ("x", "y", "heading", "head_pan")

_log = structlog.get_logger("bite.agent")


@dataclass
class AgentReport:
    """How one agent's mission ended."""

    robot: str
    status: str  # done | failed | stopped
    error: str = ""
    stats: Stats = field(default_factory=Stats)


class Agent(Observer):
    """Runs one robot of ``team``."""

    def __init__(
        self,
        team: Team,
        robot: str,
        bus: Bus,
        driver: Driver,
        *,
        world: KinematicWorld | None = None,
        state_rate: float = 20.0,
        inform: str = "focused",
        health_file: str | None = None,
    ) -> None:
        if robot not in team.robots:
            raise BiteError(f"robot {robot!r} is not in the spec (robots: {', '.join(team.robots)})")
        self.team = team
        self.robot = robot
        self.bus = bus
        self.driver = driver
        self.world = world
        self.state_rate = state_rate
        self.inform_mode = inform
        self.health_file = health_file
        self.hierarchy = team.hierarchy()
        decls = {n: FactDecl(f.type, f.initial, f.merge) for n, f in team.spec.facts.items()}
        self.store = FactStore(decls)
        self._classes: dict[str, type[Taskwork]] = {}
        self._stack: tuple[str, ...] = ()
        self._interaction = ""
        self._spent = {"decide": 0.0, "allocate": 0.0, "terminate": 0.0}
        self._decisions = 0
        self._fallbacks = 0
        self._finished_peers: dict[str, str] = {}
        self._lost: asyncio.Queue[str] = asyncio.Queue(maxsize=64)
        self._seq = 0
        self._t0: float | None = None
        self._task_s = 0.0
        self._reported = {n for n, f in team.spec.facts.items() if f.report and f.type == "number"}
        self._samples: dict[str, tuple[int, float, float]] = {}  # name -> count, sum, max

    # -- the run --------------------------------------------------------------------------------

    async def run(self) -> AgentReport:
        """Join the team, run the mission, shut down in order; never raises but for cancellation."""
        structlog.contextvars.bind_contextvars(robot=self.robot, mission=self.team.spec.mission)
        settings = self.team.spec.settings
        report = AgentReport(self.robot, "failed")
        loop = asyncio.get_running_loop()
        try:
            await self.bus.start(monitor_states=True)
            self.bus.on_state = self._on_state
            self.bus.membership.subscribe(self._on_member)
            await self.driver.start()
            self._publish("joining")
            missing = await self.bus.membership.wait_for(self.team.robots, settings.join_timeout)
            if missing:
                raise PeerLostError(
                    f"robot(s) {', '.join(sorted(missing))} did not join within {settings.join_timeout:g} s"
                )
            self._t0 = loop.time()
            _log.info("mission_started", configuration=self.team.configuration)
            try:
                async with asyncio.timeout(settings.mission_timeout):
                    await self._mission()
            except TimeoutError:
                raise BiteError(f"mission not finished within {settings.mission_timeout:g} s") from None
            report.status = "done"
            _log.info("mission_done", seconds=round(loop.time() - self._t0, 3))
        except asyncio.CancelledError:
            report.status, report.error = "stopped", "stopped by the user"
            raise
        except BiteError as exc:
            report.error = str(exc)
            _log.error("mission_failed", error=str(exc))
        finally:
            if self._t0 is not None:
                self._task_s = loop.time() - self._t0
            report.stats = self.stats()
            await self._shutdown(report)
        return report

    async def _mission(self) -> None:
        control = Control(
            self.team.graph,
            self.hierarchy,
            self.robot,
            resolve=self.team.library,
            atomic=self._atomic,
            channels=self.bus,
            observer=self,
            alive=self.bus.alive,
            attributes=self.team.attributes(),
            facts=self.store.view,
        )

        def inform(subteam: str, msg: Inform) -> None:
            # Algorithm 3's helpful informs go at low priority, behind the obligatory ones
            self.bus.inform(subteam, msg, priority="low" if msg.reason.startswith("helpful") else "high")

        wm = WorldModel(
            self.team.graph,
            self.store,
            self.robot,
            post=control.post,
            inform=inform,
            mode=self.inform_mode,
            links=self.hierarchy.links,
            team_of=self.hierarchy.members,
        )
        control.conditions = wm
        self.wm = wm

        def heard(subteam: str, msg: Inform) -> None:
            wm.offer(msg.facts, msg.sender)

        self.bus.on_inform = heard
        try:
            async with asyncio.TaskGroup() as tg:
                helpers = [
                    tg.create_task(wm.run(), name="worldmodel"),
                    tg.create_task(self._pump(wm), name="sensors"),
                    tg.create_task(self._publish_loop(), name="state"),
                    tg.create_task(self._watch(), name="membership"),
                ]
                try:
                    await control.run()
                finally:
                    for t in helpers:
                        t.cancel()
        except BaseExceptionGroup as group:
            raise group.exceptions[0] from None

    async def _shutdown(self, report: AgentReport) -> None:
        try:
            self.driver.stop()
            async with asyncio.timeout(2.0):
                await self.driver.close()
        except (TimeoutError, BiteError) as exc:
            _log.warning("driver_close_failed", error=str(exc))
        try:
            self._publish(report.status, error=report.error, stats=report.stats)
            await asyncio.sleep(LINGER)  # let the final state leave before the session closes
        except BiteError:
            pass
        await self.bus.close()

    # -- pieces ---------------------------------------------------------------------------------

    def _atomic(self, frame: Frame) -> Atomic:
        name = frame.behavior.taskwork
        if name is None:
            cls: type[Taskwork] = Idle
        else:
            if name not in self._classes:
                module, _, attr = name.partition(":")
                self._classes[name] = getattr(importlib.import_module(module), attr)
            cls = self._classes[name]
        ctx = TaskContext(
            me=self.robot,
            behavior=frame.name,
            robot=self.driver,
            params=frame.behavior.params,
            facts=self.store.view,
            set_facts=self._set_facts,
            who=self.hierarchy.who,
            attributes=self.team.attributes(),
        )
        return TaskworkRunner(cls(ctx))

    def _set_facts(self, facts: Mapping[str, Value]) -> None:
        for name in self._reported.intersection(facts):
            v = facts[name]
            if isinstance(v, (int, float)) and not isinstance(v, bool):
                n, total, worst = self._samples.get(name, (0, 0.0, -math.inf))
                self._samples[name] = (n + 1, total + v, max(worst, v))
        if not self.wm.offer(facts):
            _log.warning("facts_dropped", facts=sorted(facts), dropped=self.wm.dropped)

    async def _pump(self, wm: WorldModel) -> None:
        """Sensor readings become facts (those the spec declares).

        It also notices a robot that became unreachable (``next_reading`` raises), so it keeps
        waiting on readings even when no fact wants them.
        """
        wanted = [n for n in SENSOR_FACTS if n in self.store.decls]
        decls = self.store.decls
        sensors = any(n.startswith(("sensor_", "button_")) for n in decls)
        while True:
            r = await self.driver.next_reading()
            if not wanted and not sensors:
                continue
            values: dict[str, Value] = {"x": r.x, "y": r.y, "heading": r.heading, "head_pan": r.head_pan}
            facts = {n: values[n] for n in wanted}
            facts.update({k: v for k, v in r.sensors.items() if k in decls})
            if facts:
                wm.offer(facts)

    async def _publish_loop(self) -> None:
        """Publish the state at ``state_rate`` while the robot moves, else once a second."""
        last_pose: tuple[float, float, float] | None = None
        quiet = 0
        while True:
            await asyncio.sleep(1.0 / self.state_rate)
            r = self.driver.latest
            pose = (round(r.x), round(r.y), round(r.heading, 2))
            quiet += 1
            if pose != last_pose or quiet >= self.state_rate:
                last_pose, quiet = pose, 0
                self._publish("running")
                if self.health_file:  # container health checks read its age
                    with contextlib.suppress(OSError):
                        await asyncio.to_thread(Path(self.health_file).touch)

    def _publish(self, status: str, *, error: str = "", stats: Stats | None = None) -> None:
        r = self.driver.latest
        self._seq += 1
        final = status in ("done", "failed", "stopped")
        state = RobotState(
            sender=self.robot,
            status=status,
            stack=list(self._stack),
            interaction=self._interaction,
            pose=[round(r.x, 1), round(r.y, 1), round(r.heading, 4)],
            error=error,
            stats=stats,
            seq=self._seq,
        )
        self.bus.publish_state(state, final=final)

    def _on_state(self, state: RobotState) -> None:
        if state.sender == self.robot:
            return
        if state.status in ("done", "failed", "stopped"):
            self._finished_peers[state.sender] = state.status if not state.error else f"{state.status}: {state.error}"
        if self.world is not None and len(state.pose) == 3 and all(math.isfinite(v) for v in state.pose):
            self.world.place(state.sender, *state.pose)

    def _on_member(self, robot: str, joined: bool) -> None:
        if not joined and robot in self.team.robots and robot != self.robot:
            try:
                self._lost.put_nowait(robot)
            except asyncio.QueueFull:
                pass

    async def _watch(self) -> None:
        """Turn a teammate's disappearance into an abort (or a warning), after a short grace."""
        while True:
            robot = await self._lost.get()
            await asyncio.sleep(LOSS_GRACE)
            ended = self._finished_peers.get(robot)
            if ended == "done" or robot in self.bus.alive():
                continue
            why = f"robot {robot!r} left ({ended})" if ended else f"robot {robot!r} was lost (liveliness)"
            where = " > ".join(self._stack) or "-"
            if self.team.spec.settings.on_member_lost == "continue":
                _log.warning("member_lost", lost=robot, stack=where)
                continue
            raise PeerLostError(f"{why} while running {where}")

    # -- kernel observer ------------------------------------------------------------------------

    def stack(self, control: GraphRun, frames: tuple[Frame, ...]) -> None:
        if control.depth == 0:
            self._stack = tuple(f.name for f in frames)
            if self._t0 is not None:
                self._publish("running")

    def interaction_started(self, control: GraphRun, ctx: InteractionContext) -> None:
        if control.depth == 0:
            self._interaction = f"{ctx.protocol} {ctx.kind} @{ctx.behavior.name}"
            self._publish("running")

    def interaction_ended(self, control: GraphRun, ctx: InteractionContext, seconds: float, outcome: str) -> None:
        if control.depth != 0:
            return
        self._spent[ctx.kind] += seconds
        self._decisions += 1
        if outcome != "ok":
            self._fallbacks += 1
            _log.warning("interaction_fallback", decision=ctx.instance, protocol=ctx.protocol, outcome=outcome)
        result = describe_result(ctx.result)
        _log.debug(
            "interaction_done",
            decision=ctx.instance,
            protocol=ctx.protocol,
            result=result,
            ms=round(seconds * 1e3, 2),
        )
        self._interaction = ""
        with contextlib.suppress(BiteError):
            self.bus.publish_decision(
                DecisionRecord(
                    sender=self.robot,
                    instance=ctx.instance,
                    point=ctx.behavior.name,
                    kind=ctx.kind,
                    protocol=ctx.protocol,
                    subteam=ctx.subteam,
                    members=sorted(ctx.members),
                    result=result,
                    outcome=outcome,
                    fallback=outcome.startswith("fallback"),
                    started=time.time() - seconds,
                    ms=round(seconds * 1e3, 3),
                )
            )

    def stats(self) -> Stats:
        """What this agent measured so far."""
        c = self.bus.counters
        return Stats(
            task_s=round(self._task_s, 4),
            decide_s=round(self._spent["decide"], 4),
            allocate_s=round(self._spent["allocate"], 4),
            terminate_s=round(self._spent["terminate"], 4),
            decisions=self._decisions,
            fallbacks=self._fallbacks,
            messages=c.sent,
            bytes=c.sent_bytes,
            dropped=c.malformed + c.spoofed + c.overflow + c.evicted,
            by_kind=dict(c.by_tag),
            extras=self._extras(),
        )

    def _extras(self) -> dict[str, float]:
        out: dict[str, float] = {}
        for name, (n, total, worst) in sorted(self._samples.items()):
            out[f"{name}.mean"] = round(total / n, 2)
            out[f"{name}.max"] = round(worst, 2)
        astats = getattr(self.driver, "stats", None)
        if astats is not None and self._task_s > 0:
            wall = self._task_s
            out["adapter.walk_records_per_s"] = round(astats.walk_records / wall, 1)
            out["adapter.head_records_per_s"] = round(astats.head_records / wall, 1)
            out["adapter.worldstate_per_s"] = round(astats.worldstate_packets / wall, 1)
            out["adapter.reconnects"] = float(astats.reconnects)
            out["adapter.garbled"] = float(astats.garbled)
        return out


def describe_result(result: object) -> str:
    """A committed result as text: the choice, ``robot=child`` pairs, or the next child / ``-``."""
    if isinstance(result, DecideResult):
        return result.choice
    if isinstance(result, AllocateResult):
        return ",".join(f"{r}={c}" for r, c in sorted(result.assignment.items()))
    if isinstance(result, TerminateResult):
        return result.next or "-"
    return "" if result is None else repr(result)


def start_pose(team: Team, robot: str) -> tuple[float, float, float]:
    """The robot's start pose from the spec (mm, mm, rad), or a line abreast by default."""
    spec = {r.id: r for r in team.spec.robots}[robot]
    if spec.start is not None:
        x, y, deg = spec.start
        return x, y, math.radians(deg)
    i = team.robots.index(robot)
    return 0.0, 600.0 * i, 0.0
