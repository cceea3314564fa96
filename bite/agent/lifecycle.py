"""One robot's agent: join the team, run the mission, shut down in order.

An :class:`Agent` is built by :func:`bite.agent.assembly.open_agent` from one
:class:`~bite.agent.config.AgentConfig`; it owns no wiring of its own. :meth:`Agent.run`:

1. starts the bus (liveliness token, subscriptions), marks which spec it runs (a token every
   teammate sees, one that starts later too), starts the robot driver, publishes "joining" (for
   monitors), and waits until every robot of the spec is alive and runs the same spec
   (``settings.join_timeout``), saying every few seconds whom it still waits for;
2. runs the mission under one TaskGroup, bounded by ``settings.mission_timeout``: the kernel
   (Algorithm 1) while the world model, the sensor pump, the telemetry publisher, the team watch
   and any driver service (a kinematic world's ticker) run beside it; the mission ends when the
   kernel's stack is empty;
3. shuts down in order and bounded, whatever the cause (done, error, Ctrl-C): stop the running
   behavior, stop the robot, mark how it ended (the whole team sees it), publish the final state,
   linger briefly so it leaves, close the bus.

Failures never escape :meth:`Agent.run` but as cancellation: they end in the report's ``error``
(a user-code failure with its file and line, and its traceback in ``report.traceback``).
"""

from __future__ import annotations

import asyncio
import contextlib
import traceback
from collections.abc import Callable, Coroutine, Sequence
from typing import Any

import msgspec
import structlog

from ..bus import Bus
from ..errors import BiteError, DuplicateRobotError, MissionTimeout, PeerLostError, SpecMismatchError, TaskworkError
from ..kernel import Control, Value
from ..robots import Driver
from ..spec import Team
from ..worldmodel import WorldModel
from .config import AgentConfig, AgentReport
from .teamwatch import END, SPEC, TeamWatch, spec_mark
from .telemetry import Telemetry

__all__ = ["SENSOR_FACTS", "Agent"]

LINGER = 0.2
JOIN_PROGRESS_S = 5.0
JOIN_STEP = 0.3  # seconds between looks at the join (a teammate may refuse this robot's spec meanwhile)
SENSOR_FACTS = ("x", "y", "heading", "head_pan")

_log = structlog.get_logger("bite.agent")

Service = Callable[[], Coroutine[Any, Any, None]]


class Agent:
    """Runs one robot of a team; built by :func:`bite.agent.assembly.open_agent`."""

    def __init__(
        self,
        config: AgentConfig,
        team: Team,
        *,
        bus: Bus,
        driver: Driver,
        world_model: WorldModel,
        control: Control,
        telemetry: Telemetry,
        watch: TeamWatch,
        services: Sequence[Service] = (),
        recording: Service | None = None,
    ) -> None:
        self.config = config
        self.robot = config.robot
        self.team = team
        self.bus = bus
        self.driver = driver
        self.world_model = world_model
        self.control = control
        self.telemetry = telemetry
        self.watch = watch
        self.services = tuple(services)
        self.recording = recording  # records from before the join until the final state is out
        self._closed = False

    async def run(self) -> AgentReport:
        """Join the team, run the mission, shut down in order; never raises but for cancellation.

        The recording (if any) runs beside it from before the join until the shutdown has sent the
        final state, and is cancelled then; its failure is logged and changes nothing else.
        """
        if self.recording is None:
            return await self._run()
        async with asyncio.TaskGroup() as tg:
            recording = tg.create_task(self._recorded(self.recording), name="recording")
            try:
                return await self._run()
            finally:
                recording.cancel()

    @staticmethod
    async def _recorded(recording: Service) -> None:
        try:
            await recording()
        except Exception as exc:
            _log.error("recording_failed", error=repr(exc))

    async def _run(self) -> AgentReport:
        structlog.contextvars.bind_contextvars(robot=self.robot, mission=self.team.spec.mission)
        settings = self.team.spec.settings
        report = AgentReport(robot=self.robot, status="failed", config=self.config)
        loop = asyncio.get_running_loop()
        t0: float | None = None
        try:
            await self.bus.start(states=True)
            self.bus.mark(SPEC, spec_mark(self.watch.fingerprint))
            self.bus.membership.subscribe(self.watch.on_member)
            await self.driver.start()
            self.telemetry.publish("joining")
            await self._join(settings.join_timeout)
            t0 = loop.time()
            self.telemetry.begin()
            _log.info("mission_started", configuration=self.team.configuration)
            try:
                async with asyncio.timeout(settings.mission_timeout):
                    await self._mission()
            except TimeoutError:
                raise MissionTimeout(f"mission not finished within {settings.mission_timeout:g} s") from None
            report.status = "done"
            _log.info("mission_done", seconds=round(loop.time() - t0, 3))
        except asyncio.CancelledError:
            report.status, report.error = "stopped", "stopped by the user"
            raise
        except DuplicateRobotError:
            report.error = "duplicate robot id"
            raise  # bad input, not a failed mission: the caller exits 2
        except SpecMismatchError as exc:
            report.error = str(exc)
            _log.error("mission_refused", error=report.error)
            raise  # bad input too: the caller exits 2
        except TaskworkError as exc:
            report.error = str(exc)
            report.traceback = "".join(traceback.format_exception(exc.error))
            _log.error("mission_failed", error=str(exc), where=exc.where)
            _log.debug("taskwork_traceback", traceback=report.traceback)
        except BiteError as exc:
            report.error = str(exc)
            _log.error("mission_failed", error=str(exc))
        finally:
            if t0 is not None:
                self.telemetry.task_s = loop.time() - t0
                self.telemetry.end()
            self._judge_splits(report)
            await self._shutdown(report)  # lingers for the final state, which the recording then has
        return report

    def _judge_splits(self, report: AgentReport) -> bool:
        """Put the splits seen so far into the report; True if one turns a "done" into "failed".

        Asked again while the agent shuts down: a teammate's state that shows a split may arrive
        just after this robot's mission ended, and a robot that saw a split must not end done.
        """
        splits = self.watch.split_list()
        report.stats = msgspec.structs.replace(self.telemetry.stats(), splits=splits)
        if splits and report.status == "done" and self.team.spec.settings.on_split == "fail":
            report.status = "failed"
            report.error = f"split: members committed different results ({'; '.join(splits)})"
            _log.error("mission_failed", error=report.error)
            return True
        return False

    async def _join(self, within: float) -> None:
        """Wait until every robot of the spec is alive, saying whom it waits for."""
        loop = asyncio.get_running_loop()
        deadline = loop.time() + within
        progress = loop.time() + JOIN_PROGRESS_S
        while True:  # in short steps: a teammate that refused this robot's spec may leave before all are in
            step = min(JOIN_STEP, deadline - loop.time())
            missing = await self.bus.membership.wait_for(self.team.robots, max(step, 0.0))
            self.watch.check_duplicate()
            self.watch.check_spec()
            if not missing:
                break
            if loop.time() >= deadline:
                raise PeerLostError(f"robot(s) {', '.join(sorted(missing))} did not join within {within:g} s")
            if loop.time() >= progress:
                progress += JOIN_PROGRESS_S
                _log.info("waiting_for_teammates", missing=sorted(missing), left_s=round(deadline - loop.time()))
        await self._agree_on_spec(deadline, within)

    async def _agree_on_spec(self, deadline: float, within: float) -> None:
        """Wait until every teammate's ``spec`` mark said which spec it runs; refuse a different one.

        A mark is a liveliness token, so a teammate that subscribed after it was declared sees it
        too. :class:`SpecMismatchError` names both robots and what differs.
        """
        loop = asyncio.get_running_loop()
        watch = self.watch
        others = [r for r in self.team.robots if r != self.robot]
        while True:
            watch.check_spec()
            unheard = [r for r in others if r not in watch.fingerprints]
            if not unheard:
                return
            left = deadline - loop.time()
            if left <= 0:
                raise PeerLostError(
                    f"robot(s) {', '.join(unheard)} joined but never said which spec they run within {within:g} s"
                )
            watch.heard_spec.clear()
            with contextlib.suppress(TimeoutError):
                async with asyncio.timeout(min(JOIN_STEP, left)):
                    await watch.heard_spec.wait()

    async def _mission(self) -> None:
        try:
            async with asyncio.TaskGroup() as tg:
                helpers = [
                    tg.create_task(self.world_model.run(), name="worldmodel"),
                    tg.create_task(self._pump(), name="sensors"),
                    tg.create_task(self.telemetry.run(), name="state"),
                    tg.create_task(self.watch.run(), name="membership"),
                    tg.create_task(self.watch.clock(), name="clock"),
                    *(tg.create_task(s(), name="service") for s in self.services),
                ]
                try:
                    await self.control.run()
                finally:
                    for t in helpers:
                        t.cancel()
        except BaseExceptionGroup as group:
            first, *others = group.exceptions
            for other in others:
                _log.warning("also_failed", error=repr(other))
            raise first from None

    async def _pump(self) -> None:
        """Sensor readings become facts (those the spec declares).

        It also notices a robot that became unreachable (``next_reading`` raises), so it keeps
        waiting on readings even when no fact wants them.
        """
        decls = self.world_model.store.decls
        wanted = [n for n in SENSOR_FACTS if n in decls]
        sensors = any(n.startswith(("sensor_", "button_")) for n in decls)
        while True:
            r = await self.driver.next_reading()
            if not wanted and not sensors:
                continue
            values: dict[str, Value] = {"x": r.x, "y": r.y, "heading": r.heading, "head_pan": r.head_pan}
            facts = {n: values[n] for n in wanted}
            facts.update({k: v for k, v in r.sensors.items() if k in decls})
            if facts:
                self.world_model.offer(facts)

    async def _shutdown(self, report: AgentReport) -> None:
        try:
            self.driver.stop()
            async with asyncio.timeout(2.0):
                await self.driver.close()
        except (TimeoutError, BiteError) as exc:
            _log.warning("driver_close_failed", error=str(exc))
        try:
            self._judge_splits(report)  # a split seen while the robot stopped counts too
            self.telemetry.flush_commits()  # the last commits, for the teammates to compare
            self.bus.mark(END, report.status)  # before the token goes: the team sees it ended, not lost
            self.telemetry.publish(report.status, error=report.error, stats=report.stats)
            await asyncio.sleep(LINGER)  # let the final state leave before the session closes
            if self._judge_splits(report):  # seen during the linger: the final state said done
                self.telemetry.publish(report.status, error=report.error, stats=report.stats)
                await asyncio.sleep(LINGER)
        except BiteError:
            pass
        await self.close()

    async def close(self) -> None:
        """Release the bus; idempotent (the driver is started and closed by :meth:`run`)."""
        if self._closed:
            return
        self._closed = True
        await self.bus.close()
