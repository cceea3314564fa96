"""What an agent tells the world about itself: its state, its decisions, its figures.

:class:`Telemetry` is the kernel's observer at the task's level (depth 0). It keeps the stack and
the running interaction, times every interaction by kind, publishes a :class:`RobotState` when the
pose changes (at most ``state_rate`` times a second) or the stack does (at most every
``STACK_INTERVAL`` s: changes in between are coalesced into the newest state, which always goes
out, and names the last interaction that ran; a final state goes at once), wakes on the robot's readings
rather than on a timer, so an idle robot costs one heartbeat state every ``HEARTBEAT`` seconds
(for monitors: teammates already have what it repeats),
publishes a :class:`DecisionRecord` for every committed decision (with what a fallback
chose), samples the facts the spec marks ``report``, and assembles the agent's :class:`Stats`.

A state goes to the subteam the robot works in (:meth:`bite.bus.Bus.publish_state`): the
innermost team behavior with teammates in it on its stack when it last entered a behavior.
Leaving behaviors does not move it out, nor entering one it works alone in (no such behavior on
the stack), so a robot whose squad ended tells its squad, not the whole team, how it lingers and
how it ended. The first state of the mission goes one ``STACK_INTERVAL`` after it starts, with
the stack as it is then: a team that splits into subteams at once does not tell the whole team
where each robot begins.

``Stats.cpu_s`` is the CPU time of the mission (from :meth:`Telemetry.begin` to
:meth:`Telemetry.end`), read from the process's clock (every thread: the event loop's and
zenoh's). A ``bite-agent`` process runs one agent, so that is its own. Agents of one process
(``bite run`` without ``--processes``) share one loop and one zenoh session, and no thread's
clock is one agent's: the process's CPU is shared out evenly among the agents whose missions
run at the time (the embedded router and monitor of ``bite run`` included).
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import time
from collections.abc import Callable, Iterable, Mapping
from pathlib import Path

import structlog

from ..bus import Alarms, Bus, DecisionRecord, RobotState, Stats
from ..errors import BiteError
from ..kernel import (
    WHOLE_TEAM,
    AllocateResult,
    DecideResult,
    Frame,
    GraphRun,
    InteractionContext,
    Observer,
    TerminateResult,
    Value,
)
from ..logs import LEVELS
from ..robots import Driver

__all__ = ["HEARTBEAT", "CpuShares", "Telemetry", "describe_result", "next_in_ring"]

HEARTBEAT = 1.0  # seconds between states when nothing changes
COMMITS_DELAY = 0.1  # seconds a commit waits for others to go with it to the next member of its ring
STACK_INTERVAL = 0.5  # at least this long between states that only a stack change triggers

_log = structlog.get_logger("bite.agent")

RECENT = 8  # commits carried by every state message, so teammates can compare
MAX_COMMITS = 4096  # commits kept for the final report


def describe_result(result: object) -> str:
    """A committed result as text: the choice, ``robot=child`` pairs, or the next child / ``-``."""
    if isinstance(result, DecideResult):
        return result.choice
    if isinstance(result, AllocateResult):
        return ",".join(f"{r}={c}" for r, c in sorted(result.assignment.items()))
    if isinstance(result, TerminateResult):
        return result.next or "-"
    return "" if result is None else repr(result)


class CpuShares:
    """The process's CPU time, shared out evenly among the missions running in it meanwhile."""

    def __init__(self, clock: Callable[[], float] = time.process_time) -> None:
        self._clock = clock
        self._last = clock()
        self._running: dict[object, float] = {}  # mission -> CPU seconds shared out to it so far

    def _settle(self) -> None:
        now = self._clock()
        if self._running:
            share = (now - self._last) / len(self._running)
            for who in self._running:
                self._running[who] += share
        self._last = now

    def start(self, who: object) -> None:
        """``who``'s mission starts: it shares the CPU spent from now on."""
        self._settle()
        self._running[who] = 0.0

    def read(self, who: object) -> float:
        """The CPU seconds ``who`` was given so far (0 for a mission that never started)."""
        self._settle()
        return self._running.get(who, 0.0)

    def stop(self, who: object) -> float:
        """``who``'s mission ended: its CPU seconds (it takes no more)."""
        spent = self.read(who)
        self._running.pop(who, None)
        return spent


CPU = CpuShares()  # one per process: its agents share its clock


def next_in_ring(robot: str, members: list[str]) -> str:
    """The member after ``robot`` in the sorted ``members``, the first after the last ("" when it
    is alone). Each member's commit goes to the next one, which compares it with its own: around
    the ring every pair of neighbours is compared, so members that committed differently are
    noticed by at least two of them, whatever the size of the instance, for one commit received
    per member (several decisions' in one message, :data:`COMMITS_DELAY`)."""
    if len(members) < 2 or robot not in members:
        return ""
    return members[(members.index(robot) + 1) % len(members)]


class Telemetry(Observer):
    """Observes one agent's task run and publishes what monitors need."""

    nested = False  # the task's own run only: interactions' inner runs skip these hooks

    def __init__(
        self,
        robot: str,
        bus: Bus,
        driver: Driver,
        *,
        reported: frozenset[str] = frozenset(),
        state_rate: float = 20.0,
        health_file: str | None = None,
        on_commit: Callable[[str, str], None] | None = None,
        dropped: Callable[[], Iterable[str]] = tuple,
    ) -> None:
        self.on_commit = on_commit
        self.dropped = dropped  # the teammates this robot gave up on, for its states
        self.robot = robot
        self.bus = bus
        self.driver = driver
        self.state_rate = state_rate
        self.health_file = health_file
        self.reported = reported
        self._frames: tuple[Frame, ...] = ()  # the task's stack as last observed (names made when read)
        self._subteams: tuple[str, ...] = ()  # the stack's subteams the bus was last told of
        self._home = WHOLE_TEAM  # where its state was last told to go
        self._ring: dict[str, dict[str, str]] = {}  # member -> commits queued for it (next_in_ring)
        self._ring_flush: asyncio.TimerHandle | None = None
        self.interaction = ""
        self.alarms: Alarms | None = None  # this robot's interrupts (preemptions, unacked alarms), if any
        self.running = False  # publish on stack changes only once the mission runs
        self.spent = {"decide": 0.0, "allocate": 0.0, "terminate": 0.0}
        self.decisions = 0
        self.fallbacks = 0
        self.rejected: dict[str, int] = {}
        self.commits: dict[str, str] = {}  # instance -> committed result (depth 0), in order
        self.task_s = 0.0
        self.cpu_s: float | None = None  # the mission's CPU seconds, once it ended
        self._seq = 0
        self._last = -math.inf  # time.monotonic() of the last state published
        self._flush: asyncio.TimerHandle | None = None  # a coalesced state waiting to go
        self._recent = ""  # the last interaction started since the last state
        self._samples: dict[str, tuple[int, float, float]] = {}  # name -> count, sum, max

    # -- kernel observer ------------------------------------------------------------------------

    @property
    def stack_names(self) -> tuple[str, ...]:
        """The behaviors on the task's stack, outermost first."""
        return tuple(f.name for f in self._frames)

    def stack(self, run: GraphRun, frames: tuple[Frame, ...]) -> None:
        if run.depth == 0:
            popped = len(frames) < len(self._frames) and all(a is b for a, b in zip(frames, self._frames, strict=False))
            self._frames = frames  # a stack changes several times per decision; a state goes at most every 0.5 s
            if not popped:  # a behavior entered: where the robot works now
                home = next((f.subteam for f in reversed(frames) if f.behavior.team and len(f.members) > 1), None)
                self._home = home or self._home
            # subscriptions follow membership: the subteams of the stack. Told only when they
            # change (most pushes and pops stay in one subteam), never for the empty stack a
            # mission ends with (the team stays subscribed)
            if frames:
                subteams = tuple([f.subteam for f in frames])
                if subteams != self._subteams:
                    self._subteams = subteams
                    self.bus.scope(subteams)
            if self.running and self._flush is None:
                self.changed()

    def interaction_started(self, run: GraphRun, ctx: InteractionContext) -> None:
        if run.depth == 0:
            self.interaction = self._recent = f"{ctx.protocol} {ctx.kind} @{ctx.behavior.name}"
            if self._flush is None:
                self.changed()

    def interaction_ended(self, run: GraphRun, ctx: InteractionContext, seconds: float, outcome: str) -> None:
        for why, n in ctx.rejected.items():  # nested protocols' rejections are summed into it (GraphRun._absorb)
            self.rejected[why] = self.rejected.get(why, 0) + n
            _log.warning("messages_rejected", protocol=ctx.protocol, why=why, count=n)
        if run.depth != 0:
            return
        self.spent[ctx.kind] += seconds
        self.decisions += 1
        result = describe_result(ctx.result)
        fallback = outcome.startswith("fallback")
        if outcome != "ok":
            self.fallbacks += 1
            _log.warning("interaction_fallback", protocol=ctx.protocol, outcome=outcome, chose=result)
        if LEVELS.info:  # built only when kept (see bite.logs.LEVELS)
            _log.info(
                "decision", protocol=ctx.protocol, point=ctx.behavior.name, result=result, ms=round(seconds * 1e3, 2)
            )
        self.interaction = ""
        if not outcome.startswith("failed"):
            self.commits[ctx.instance] = result
            while len(self.commits) > MAX_COMMITS:
                del self.commits[next(iter(self.commits))]
            if self.on_commit is not None:
                self.on_commit(ctx.instance, result)
        members = sorted(ctx.members)
        record = DecisionRecord(
            sender=self.robot,
            instance=ctx.instance,
            point=ctx.behavior.name,
            kind=ctx.kind,
            protocol=ctx.protocol,
            subteam=ctx.subteam,
            members=members,
            result=result,
            outcome=outcome,
            fallback=fallback,
            started=time.time() - seconds,
            ms=round(seconds * 1e3, 3),
        )
        if not outcome.startswith("failed"):
            self._for_ring(ctx.instance, result, members)
        try:  # not contextlib.suppress: a decision's path is short, and each call on it counts
            self.bus.publish_decision(record)
        except BiteError:  # the bus closed meanwhile
            pass

    def _for_ring(self, instance: str, result: str, members: list[str]) -> None:
        """Queue a commit for the next member of the instance's ring; the queue goes within
        ``COMMITS_DELAY`` (off the decision's path, several decisions' commits in one message)."""
        to = next_in_ring(self.robot, members)
        if not to:
            return
        self._ring.setdefault(to, {})[instance] = result
        if self._ring_flush is None:
            self._ring_flush = asyncio.get_running_loop().call_later(COMMITS_DELAY, self.flush_commits)

    def flush_commits(self) -> None:
        """Send the queued commits now (the shutdown does, before the final state)."""
        if self._ring_flush is not None:
            self._ring_flush.cancel()
            self._ring_flush = None
        queued, self._ring = self._ring, {}
        for to, commits in queued.items():
            with contextlib.suppress(BiteError):  # the bus closed meanwhile
                self.bus.publish_commits(to, commits)

    # -- state ----------------------------------------------------------------------------------

    def changed(self, *, moving: bool = False) -> None:
        """The state changed: publish it now, or as soon as the rate allows (changes in between
        are coalesced into that one state); a moving robot's pose goes at ``state_rate``, a
        stack change at most every ``STACK_INTERVAL`` s."""
        interval = 1.0 / self.state_rate if moving else max(1.0 / self.state_rate, STACK_INTERVAL)
        delay = self._last + interval - time.monotonic()
        if self._flush is not None:
            if not moving or self._flush.when() <= asyncio.get_running_loop().time() + delay:
                return
            self._flush.cancel()  # a moving robot's pose should not wait for the stack's interval
        self._flush = asyncio.get_running_loop().call_later(max(0.0, delay), self._publish_changed)

    def _publish_changed(self) -> None:
        self._flush = None
        with contextlib.suppress(BiteError):  # the bus closed meanwhile
            self.publish("running")

    def publish(
        self, status: str, *, error: str = "", stats: Stats | None = None, wide: bool = False, beat: bool = False
    ) -> None:
        """Publish this robot's state now (a final one reliably; to the whole team, as one
        ``wide``; else to the subteam it works in now). A heartbeat (``beat``: nothing changed
        since the last state) goes to monitors only, unless the robot dropped teammates: its
        subteam takes the drops up from its states (one view of the team)."""
        if self._flush is not None:
            self._flush.cancel()
            self._flush = None
        self._last = time.monotonic()
        r = self.driver.latest
        recent, self._recent = self._recent, ""
        self._seq += 1
        state = RobotState(
            sender=self.robot,
            status=status,
            stack=list(self.stack_names),
            interaction=self.interaction or recent,  # one that ran between two states shows too
            pose=[round(r.x, 1), round(r.y, 1), round(r.heading, 4)],
            error=error,
            stats=stats,
            seq=self._seq,
            recent=dict(list(self.commits.items())[-RECENT:]),
            dropped=sorted(self.dropped()),
        )
        final = status in ("done", "failed", "stopped")
        # before the mission, and a heartbeat that lists no drop: monitors only (None)
        where = self._home if self.running and not (beat and not state.dropped) else None
        self.bus.publish_state(state, subteam=where, final=final, wide=wide)

    async def run(self) -> None:
        """Publish the state when the robot moves (at most ``state_rate`` a second), and a
        heartbeat state every ``HEARTBEAT`` s; between readings this sleeps."""
        last_pose: tuple[float, float, float] | None = None
        while True:
            try:
                async with asyncio.timeout(HEARTBEAT):
                    await self.driver.next_reading()
            except TimeoutError:
                pass
            except BiteError:  # an unreachable robot: the sensor pump reports it; keep the heartbeat
                await asyncio.sleep(1.0 / self.state_rate)
            r = self.driver.latest
            pose = (round(r.x), round(r.y), round(r.heading, 2))
            if pose != last_pose:
                last_pose = pose
                self.changed(moving=True)
                await asyncio.sleep(1.0 / self.state_rate)  # readings in between add nothing
            elif time.monotonic() - self._last >= HEARTBEAT:
                self.publish("running", beat=True)
                if self.health_file:  # container health checks read its age
                    with contextlib.suppress(OSError):
                        await asyncio.to_thread(Path(self.health_file).touch)

    # -- figures --------------------------------------------------------------------------------

    def begin(self) -> None:
        """The mission runs: states go on stack changes (the first one ``STACK_INTERVAL`` from
        now), and its CPU time counts from now."""
        self.running = True
        self._last = time.monotonic()
        CPU.start(self)

    def end(self) -> None:
        """The mission ended: its CPU time is final (idempotent)."""
        if self.cpu_s is None:
            self.cpu_s = CPU.stop(self)

    def sample(self, facts: Mapping[str, Value]) -> None:
        """Note the values of the facts the spec reports (mean and max go into the stats)."""
        for name in self.reported.intersection(facts):
            v = facts[name]
            if isinstance(v, (int, float)) and not isinstance(v, bool):
                n, total, worst = self._samples.get(name, (0, 0.0, -math.inf))
                self._samples[name] = (n + 1, total + v, max(worst, v))

    def stats(self) -> Stats:
        """What this agent measured so far."""
        c = self.bus.counters
        return Stats(
            task_s=round(self.task_s, 4),
            decide_s=round(self.spent["decide"], 4),
            allocate_s=round(self.spent["allocate"], 4),
            terminate_s=round(self.spent["terminate"], 4),
            decisions=self.decisions,
            fallbacks=self.fallbacks,
            messages=c.sent,
            bytes=c.sent_bytes,
            received=c.received - c.state_received - c.commits_received,  # the bus decodes those too
            received_states=c.state_received,
            received_commits=c.commits_received,
            cpu_s=round(CPU.read(self) if self.cpu_s is None else self.cpu_s, 4),
            dropped=c.malformed + c.spoofed + c.overflow + c.evicted + c.errors,
            by_kind=dict(c.by_tag),
            rejected=dict(self.rejected),
            commits=dict(self.commits),
            extras=self._extras(),
            preemptions=list(self.alarms.preemptions) if self.alarms is not None else [],
            unacked=list(self.alarms.unacked) if self.alarms is not None else [],
        )

    def _extras(self) -> dict[str, float]:
        out: dict[str, float] = {}
        for name, (n, total, worst) in sorted(self._samples.items()):
            out[f"{name}.mean"] = round(total / n, 2)
            out[f"{name}.max"] = round(worst, 2)
        if self.task_s > 0:
            out.update(self.driver.figures(self.task_s))
        return out
