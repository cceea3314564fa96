"""Algorithm 1 on a task graph: atomic behaviors run as tasks, conditions end them.

:class:`Control` is the kernel's run of a robot's task behavior graph. The stack machinery and the
points (Decide, Allocate, Terminate) are :class:`~bite.kernel.run.GraphRun`'s; what this module
adds is how line 4 executes when a world model watches conditions (:class:`Leaves`, the run's
:class:`~bite.kernel.run.Line4`):

- every atomic behavior runs as a task of the run's TaskGroup; its ``setup`` (if any) first, and
  its own termination condition counts only after that setup, so facts a behavior resets when it
  starts are never judged stale. It starts where it stands, in its task's own context, until it
  first waits (:func:`~bite.kernel.inline.drive`): one that returns at once needs no task, so it
  costs no turns of the event loop;
- the loop is event driven: it sleeps on its :class:`~bite.kernel.interfaces.Inbox`, woken by
  condition truths from the world model, by an atomic behavior finishing, and by interaction
  results (awaited as sub-runs);
- the outermost behavior whose termination condition holds wins (its descendants are popped).

Without a condition link (``conditions=None``, as in small tests and benchmarks) no condition
ever holds and preconditions count as met: behaviors end only when their code returns.

Interrupts (:mod:`.preempt`): when truths in which an interrupt of a behavior on the stack holds
reach the inbox, or a teammate's alarm arrives (:meth:`Control.alarm`), the run's task is
cancelled wherever it waits (a behavior's event, an interaction in flight, which then commits
nothing), the cancellation is taken back, the stack is popped down to and including the
interrupted behavior without its termination point, and the handler is pushed for the same
subteam. When the handler ends, the interrupt's ``resume`` says what follows.

Re-allocation: :meth:`Control.reallocate` (the team watch calls it when a teammate is lost and the
spec says ``on_member_lost: reallocate``) makes the loop pop back to the innermost behavior on the
stack that allocated children among a subteam including the lost robot, and run that allocation
again among the survivors (a new decision instance, numbered alike by every survivor).

Errors: taskwork that raises (built, set up, run) ends the run with :class:`TaskworkError`
naming the behavior, the phase and the line; a failing ``stop`` is logged, not raised.
Cancellation stops the running behavior (its ``stop`` awaited, bounded) and propagates.
"""

from __future__ import annotations

import asyncio
import contextvars
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import structlog

from .conditions import Value
from .errors import TaskworkError
from .graph import Behavior, BehaviorGraph
from .hierarchy import WHOLE_TEAM, TeamHierarchy
from .inline import drive, within
from .interaction import ChannelFactory
from .interfaces import (
    Atomic,
    Collaborators,
    ConditionLink,
    Finished,
    Inbox,
    Lost,
    Observer,
    Ready,
    Resolver,
    Truths,
    Wake,
)
from .preempt import Alarm, AlarmLink
from .run import GraphRun, Preempted, Reexpand
from .stack import Frame

__all__ = ["Control"]

STOP_TIMEOUT = 2.0
_log = structlog.get_logger("bite.kernel")


@dataclass
class _Leaf:
    """The atomic behavior on top of the stack, its task (None if it ended before it ever
    waited), and whether its setup is done."""

    frame: Frame
    atomic: Atomic
    task: asyncio.Task[None] | None
    ready: bool


class Control(GraphRun):
    """One robot's run of its task behavior graph (depth 0), linked to a world model."""

    def __init__(
        self,
        graph: BehaviorGraph,
        hierarchy: TeamHierarchy,
        me: str,
        *,
        resolve: Resolver,
        atomic: Callable[[Frame], Atomic],
        channels: ChannelFactory | None = None,
        conditions: ConditionLink | None = None,
        inbox: Inbox | None = None,
        observer: Observer | None = None,
        root_subteam: str = WHOLE_TEAM,
        instance_prefix: str = "",
        attributes: Mapping[str, Mapping[str, Value]] | None = None,
        alive: Callable[[], frozenset[str]] | None = None,
        facts: Mapping[str, Value] | None = None,
        alarms: AlarmLink | None = None,
    ) -> None:
        services = Collaborators(
            resolve=resolve,
            channels=channels,
            observer=observer or Observer(),
            attributes=attributes or {},
            alive=alive,
            facts=facts if facts is not None else {},
        )
        super().__init__(graph, hierarchy, me, services, root_subteam=root_subteam, instance_prefix=instance_prefix)
        self.inbox = inbox if inbox is not None else Inbox()
        self.conditions = conditions
        self.line4: Leaves = Leaves(self, atomic, self.inbox, conditions)
        self.alarms = alarms
        self._interruptible = any(b.interrupts for b in graph.behaviors.values())
        if self._interruptible:  # a graph without interrupts pays nothing for them
            self.inbox.on_interrupt = self._detected
        self._entries: dict[tuple[str, ...], int] = {}  # how often each path with interrupts was entered
        self._epochs: dict[int, int] = {}  # frame id -> which entry of its path it is (behaviors with interrupts)
        self._early: dict[tuple[tuple[str, ...], int], Alarm] = {}  # alarms for entries not reached yet
        self._pending: tuple[Frame, Alarm] | None = None  # the preemption the cancelled task is to make
        self._task: asyncio.Task[None] | None = None  # the run's own task, while it runs
        self._cancelling = 0  # its cancellation count when the run started

    async def post(self, truths: Truths) -> None:
        """Deliver fresh condition truths; never waits (see :class:`~bite.kernel.interfaces.Inbox`)."""
        await self.inbox.post(truths)

    def reallocate(self, robot: str) -> bool:
        """Ask the loop to re-run the nearest allocation ``robot`` took part in; False if the inbox is full."""
        return self.inbox.put_nowait(Lost(robot))

    async def run(self) -> None:
        """Run the graph from b0 until the stack is empty.

        Raises :class:`~bite.kernel.errors.InterruptAbort` when an interrupt with ``resume: abort``
        ran its handler.
        """
        line4 = self.line4
        if self._interruptible:
            self._task = task = asyncio.current_task()
            self._cancelling = task.cancelling() if task is not None else 0
        try:
            async with asyncio.TaskGroup() as tg:
                line4.tg = tg
                try:
                    await (self._preemptible() if self._interruptible else self._loop())
                finally:
                    self._task = None
                    await line4.stop_leaf()
                    line4.tg = None
        except BaseExceptionGroup as group:  # the TaskGroup wraps the loop's own error
            if len(group.exceptions) == 1:
                raise group.exceptions[0] from None
            raise

    # -- interrupts -----------------------------------------------------------------------------

    def alarm(self, alarm: Alarm) -> None:
        """A teammate's alarm (or an acknowledgement carrying it) arrived: switch now if it is for
        the entry of a behavior on the stack; keep it if that entry is not reached yet; else
        ignore it (stale, or already handled). Never waits."""
        for f in self._frames:
            if f.path == alarm.path:
                if alarm.cause not in f.members:
                    return  # not from a member of the behavior's subteam
                epoch = self._epochs.get(f.id, 0)
                if epoch == alarm.epoch:
                    self._preempt(f, alarm)
                    return
                if epoch > alarm.epoch:
                    return  # an older entry's alarm (a copy sent again after a partition)
                break
        key = (alarm.path, alarm.epoch)
        if alarm.epoch > self._entries.get(alarm.path, 0) and key not in self._early and len(self._early) < 64:
            self._early[key] = alarm  # this robot has not entered that behavior yet: it switches on entry

    def _detected(self, truths: Truths) -> None:
        """Truths in which an interrupt holds: this robot's own world model detected it. The
        outermost behavior's interrupt wins; its alarm goes out before anything is stopped."""
        if self._task is None:
            return
        fired = truths.interrupts
        for f in self._frames:
            epoch = self._epochs.get(f.id)
            if epoch is None:
                continue
            for i, it in enumerate(f.behavior.interrupts):
                if (f.name, i) in fired:
                    if self._outranked(f):
                        return
                    alarm = Alarm(f.path, epoch, i, it.do, it.resume, self.me, time.time())
                    _log.warning("interrupt_detected", behavior=f.name, handler=it.do, epoch=epoch)
                    if self.alarms is not None:
                        self.alarms.raise_alarm(alarm, f.subteam, f.members)
                    self._preempt(f, alarm)
                    return

    def _outranked(self, frame: Frame) -> bool:
        """Whether a preemption already waiting is for ``frame`` or a behavior outside it."""
        pending = self._pending
        return pending is not None and self.stack.index(pending[0]) <= self.stack.index(frame)

    def _preempt(self, frame: Frame, alarm: Alarm) -> None:
        """Make the run's task leave ``frame`` for ``alarm``'s handler (the outer one wins)."""
        if self._task is None or self._outranked(frame):
            return
        first = self._pending is None
        self._pending = (frame, alarm)
        if first:
            self._task.cancel()  # wherever it waits; taken back in _steps

    def _entered(self, frame: Frame) -> None:
        path = frame.path
        n = self._entries[path] = self._entries.get(path, 0) + 1
        self._epochs[frame.id] = n
        if self._early:
            early = self._early.pop((path, n), None)
            for key in [k for k in self._early if k[0] == path and k[1] < n]:
                del self._early[key]  # for entries this robot will never reach
            if early is not None:
                self._preempt(frame, early)

    async def _preemptible(self) -> None:
        """Algorithm 1 as :meth:`_loop` runs it, where a preemption cancels lines 3-9 wherever they
        wait, and they go on from the handler."""
        root = self.hierarchy.members(self.root_subteam)
        self._push(self.graph[self.graph.start], self.root_subteam, root)  # lines 1-2
        pending: tuple[Frame, Alarm] | None = None
        while True:
            try:
                if pending is not None:
                    await self._switch(*pending)
                    pending = None
                await self._steps()
                return
            except asyncio.CancelledError:
                pending, self._pending = self._pending, None
                task = self._task
                if pending is None or task is None or task.uncancel() > self._cancelling:
                    raise  # not (only) an interrupt: a stop from outside

    async def _switch(self, frame: Frame, alarm: Alarm) -> None:
        """Leave ``frame`` (and what runs under it) without its termination point; push the handler."""
        if self.stack.index(frame) < 0 or self._epochs.pop(frame.id, None) is None:
            return  # already gone (an outer interrupt popped it) or being left
        # from here on, a copy of the alarm (a teammate's ack) finds no entry to preempt
        at = time.time()
        if self.alarms is not None:
            self.alarms.switched(alarm, frame.subteam, at)
        _log.warning(
            "interrupted",
            behavior=frame.name,
            handler=alarm.handler,
            cause=alarm.cause,
            lag_ms=round((at - alarm.detected_at) * 1000, 3),
        )
        await self._pop_to(frame)
        await self._pop()
        self._push(self.graph[alarm.handler], frame.subteam, frame.members)
        self._handling[self._frames[-1].id] = (frame, alarm)


class Leaves:
    """Line 4 of a task graph: atomic behaviors run as tasks, conditions (if linked) end them.

    Without a condition link nothing ever holds and every precondition counts as met: a
    behavior ends only when its code returns, and nothing is waited for to choose a successor.
    """

    def __init__(
        self, run: GraphRun, atomic: Callable[[Frame], Atomic], inbox: Inbox, conditions: ConditionLink | None
    ) -> None:
        self._run = run
        self._frames = run.stack.live
        self._atomic = atomic
        self.inbox = inbox
        self.conditions = conditions
        self._version = 0
        self._truths = Truths(-1, frozenset())
        self._finished: dict[int, BaseException | None] = {}
        self._leaf: _Leaf | None = None
        self._driving = 0  # the frame whose behavior begin is running where it stands
        self._lost: set[str] = set()
        self.tg: asyncio.TaskGroup | None = None  # the run's, while it runs
        self.watches = conditions is not None

    async def execute(self) -> Frame:
        """Wait until a behavior on the stack terminates; the outermost one wins."""
        watched = self.watches
        if watched:
            await self._sync(None)
        frames = self._frames
        while True:
            if self._lost:
                self._check_lost()
            top = frames[-1]
            started = self._started(top)
            if watched:  # unwatched, no termination condition ever holds
                for f in frames:
                    if (f.id != top.id or started) and self._holds("until", f.behavior):
                        return f
            if top.id in self._finished:
                error = self._finished.pop(top.id)
                if error is None:
                    return top
                if isinstance(error, TaskworkError):
                    raise error
                raise TaskworkError(top.name, error) from error
            await self._next_event()
            if not started and self._started(top):
                await self._sync(None)  # its setup's facts are in the world model now

    def _check_lost(self) -> None:
        """Raise :class:`Reexpand` for the innermost allocation a lost teammate was part of."""
        while self._lost:
            robot = self._lost.pop()
            for f in reversed(self._frames[:-1]):
                if len(f.behavior.children) > 1 and robot in f.members:
                    raise Reexpand(f)

    def _started(self, frame: Frame) -> bool:
        """True once ``frame``'s behavior runs: its setup (if any) is done."""
        leaf = self._leaf
        return leaf is None or leaf.frame.id != frame.id or leaf.ready

    def begin(self, top: Frame) -> None:
        """Start ``top``'s behavior where it stands until it first waits; then in a task of its own."""
        if self._leaf is not None and self._leaf.frame.id == top.id:
            return
        assert self.tg is not None
        try:
            atomic = self._atomic(top)
        except TaskworkError as exc:  # reported by the loop, as if the behavior had raised
            self._finished[top.id] = exc
            return
        except Exception as exc:
            failure = TaskworkError(top.name, exc, "construction")
            failure.__cause__ = exc
            self._finished[top.id] = failure
            return
        has_setup = getattr(atomic, "setup", None) is not None
        # run it where it stands until it first waits (in the context its task would have): a
        # behavior that returns at once needs no task; one that waits goes on in its task from there
        context = contextvars.copy_context()
        self._driving = top.id
        try:
            rest = context.run(drive, self._run_leaf(top, atomic, has_setup))
        finally:
            self._driving = 0
        task: asyncio.Task[None] | None = None
        if rest is not None:
            task = self.tg.create_task(rest, name=f"behavior:{top.name}", context=context)
        self._leaf = _Leaf(top, atomic, task, ready=not has_setup)

    async def _run_leaf(self, frame: Frame, atomic: Atomic, has_setup: bool) -> None:
        error: BaseException | None = None
        try:
            if has_setup:
                await atomic.setup()  # type: ignore[attr-defined]
                ready = Ready(frame.id)
                if not self._tell(ready):
                    await self.inbox.put(ready)  # waiting only while the inbox is full
            await atomic.run()
        except asyncio.CancelledError:
            raise
        except Exception as exc:  # a taskwork bug ends the run, reported by the kernel loop
            error = exc
        finished = Finished(frame.id, error)
        if not self._tell(finished):
            await self.inbox.put(finished)

    def _tell(self, event: Ready | Finished) -> bool:
        """Queue a behavior's event for the loop; False if the inbox is full.

        A behavior without setup that returns where it started (in :meth:`begin`, the loop
        itself running it) while nothing waits in the inbox is recorded at once: it would be the
        next event the loop reads, and reading it is all the loop would do with it.
        """
        if self._driving == event.frame_id and isinstance(event, Finished) and self.inbox.empty():
            self._finished[event.frame_id] = event.error
            return True
        return self.inbox.put_nowait(event)

    async def end(self, frame: Frame) -> None:
        """``frame`` leaves the stack: stop its behavior if it is the running one."""
        if self._leaf is not None and self._leaf.frame.id == frame.id:
            await self.stop_leaf()
        self._finished.pop(frame.id, None)

    async def stop_leaf(self) -> None:
        """Cancel the running behavior's task and await its ``stop`` (each bounded)."""
        leaf, self._leaf = self._leaf, None
        if leaf is None:
            return
        if leaf.task is not None and not leaf.task.done():
            leaf.task.cancel()
            await asyncio.wait({leaf.task}, timeout=STOP_TIMEOUT)
        try:
            rest = drive(leaf.atomic.stop())  # no timer unless stop waits
            if rest is not None and not await within(rest, STOP_TIMEOUT):
                _log.warning("behavior_stop_timed_out", behavior=leaf.frame.name, seconds=STOP_TIMEOUT)
        except Exception as exc:
            _log.error("behavior_stop_failed", behavior=leaf.frame.name, exc_info=exc)

    # -- conditions -----------------------------------------------------------------------------

    async def enabled(self, b: Frame, q: Sequence[str]) -> tuple[str, ...]:
        """Lines 8c-8d: ``b``'s next behaviors whose preconditions hold, waiting until one does;
        :class:`Preempted` if a behavior on the stack terminates meanwhile."""
        if self.conditions is None:  # nothing holds, every precondition counts as met: no wait
            return tuple(q)
        await self._sync(b)
        graph = self._run.graph
        while True:
            for f in self._frames:
                if self._holds("until", f.behavior):
                    raise Preempted(f)
            enabled = tuple(s for s in q if self._holds("when", graph[s]))
            if enabled:
                return enabled
            await self._next_event()

    async def _sync(self, deciding: Frame | None) -> None:
        """Tell the world model the stack and wait for truths at least as new as it."""
        conditions = self.conditions
        if conditions is None:
            return  # no world model: nothing can hold, nothing to wait for
        self._version += 1
        await conditions.stack_changed(self._run.stack.frames, self._version, deciding)
        while self._truths.version < self._version:
            await self._next_event()

    async def _next_event(self) -> None:
        event = await self.inbox.get()
        if isinstance(event, Wake):
            if self.inbox.posted.version >= self._truths.version:
                self._truths = self.inbox.posted
        elif isinstance(event, Lost):
            self._lost.add(event.robot)  # acted on by line 4, where the stack is executing
        elif not self._on_stack(event.frame_id):
            return  # an event of a behavior already popped
        elif isinstance(event, Ready):
            if self._leaf is not None and self._leaf.frame.id == event.frame_id:
                self._leaf.ready = True
        else:
            self._finished[event.frame_id] = event.error

    def _on_stack(self, frame_id: int) -> bool:
        for f in self._frames:
            if f.id == frame_id:
                return True
        return False

    def _holds(self, kind: str, behavior: Behavior) -> bool:
        cond = behavior.until if kind == "until" else behavior.when
        if cond is None or self.conditions is None:
            return kind == "when"
        return (kind, behavior.name) in self._truths.holds
