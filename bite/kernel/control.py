"""Algorithm 1 (CONTROL): the behavior-management kernel.

This is the one central loop, so it is longer than most modules. It runs a behavior graph on a
behavior stack exactly as the paper states it:

1-2. push b0;
3.   expand: push the single child, or ``Allocate`` among several children;
4.   execute every behavior on the stack concurrently until the first terminates (its termination
     condition holds, or its atomic code returns), and pop its descendants;
5-7. pop it and ``Terminate`` (which may return a new child for the same parent);
8.   else ``Decide`` among its next behaviors whose preconditions hold; no next behavior means the
     chain ended, which terminates the parent (back to 5);
9.   repeat while the stack is not empty.

The loop is event driven: it sleeps on its inbox, woken by condition truths from the world model
(:class:`Truths`), by an atomic behavior finishing, and by interaction results (awaited inline as
sub-tasks). Interaction behaviors run through a nested :class:`Control` over their own graph.
A behavior's own termination condition counts once the behavior has started: an atomic
behavior with a ``setup`` hook (taskwork) runs it first, and the kernel re-reads the conditions
after it, so facts a behavior resets when it starts are never judged stale.
Without a condition link (an interaction's graph) nothing but the running step can end a behavior,
so steps are awaited inline rather than as tasks of their own: the same semantics, fewer hops.

Errors: an atomic behavior that raises ends the run with :class:`TaskworkError`; an interaction
that fails without a fallback propagates its :class:`InteractionError`. Cancellation stops the
running atomic behavior (its ``stop`` hook is awaited, bounded) and propagates.
"""

from __future__ import annotations

import asyncio
import contextvars
import logging
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Protocol

from .conditions import Value
from .errors import InteractionError, InteractionFailed, InteractionTimeout, TaskworkError
from .graph import Behavior, BehaviorGraph, Point
from .hierarchy import WHOLE_TEAM, TeamHierarchy
from .interaction import (
    AllocateResult,
    ChannelFactory,
    DecideResult,
    Interaction,
    InteractionContext,
    Result,
    Step,
    TerminateResult,
)
from .rules import allocate_by_ids, first_enabled
from .stack import BehaviorStack, Frame

__all__ = ["DECISION", "Atomic", "ConditionLink", "Control", "Observer", "Truths"]

STOP_TIMEOUT = 2.0
_log = logging.getLogger("bite.kernel")


@dataclass(frozen=True, slots=True)
class Truths:
    """Which watched conditions hold, as of the kernel's stack ``version``.

    ``holds`` contains ``("until", name)`` for termination conditions and ``("when", name)`` for
    preconditions that are true.
    """

    version: int
    holds: frozenset[tuple[str, str]]


DECISION: contextvars.ContextVar[str] = contextvars.ContextVar("bite_decision", default="")
"""The decision instance the current task works for ("" outside interactions); logs bind it."""


class _Wake:
    """Fresh truths are waiting in the kernel's single truths slot."""


_WAKE = _Wake()


@dataclass(frozen=True, slots=True)
class _Ready:
    frame_id: int


@dataclass(frozen=True, slots=True)
class _Finished:
    frame_id: int
    error: BaseException | None


class Atomic(Protocol):
    """The code of an atomic behavior: taskwork, or an interaction step."""

    async def run(self) -> None:
        """Act until done; returning terminates the behavior."""

    async def stop(self) -> None:
        """Clean up after being pre-empted (called after cancellation)."""


class ConditionLink(Protocol):
    """The kernel's side of the world-model queues."""

    async def stack_changed(self, frames: tuple[Frame, ...], version: int, deciding: Frame | None) -> None:
        """Tell the world model the stack (and which behavior's successors are being chosen)."""


class Observer:
    """Hooks for monitors and metrics; every method is a no-op by default."""

    def stack(self, control: Control, frames: tuple[Frame, ...]) -> None:
        """The stack changed."""

    def interaction_started(self, control: Control, ctx: InteractionContext) -> None:
        """An interaction instance opened."""

    def interaction_ended(self, control: Control, ctx: InteractionContext, seconds: float, outcome: str) -> None:
        """An interaction instance closed: ``outcome`` is "ok" or "fallback: <reason>"."""


class _Preempted(Exception):
    def __init__(self, frame: Frame) -> None:
        self.frame = frame


Resolver = Callable[[str], Interaction]


class Control:
    """One robot's run of one behavior graph (a task, or an interaction as a sub-task)."""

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
        observer: Observer | None = None,
        root_subteam: str = WHOLE_TEAM,
        instance_prefix: str = "",
        attributes: Mapping[str, Mapping[str, Value]] | None = None,
        alive: Callable[[], frozenset[str]] | None = None,
        facts: Mapping[str, Value] | None = None,
        depth: int = 0,
        inbox_size: int = 256,
    ) -> None:
        self.graph = graph
        self.hierarchy = hierarchy
        self.me = me
        self.resolve = resolve
        self._atomic = atomic
        self.channels = channels
        self.conditions = conditions
        self.observer = observer or Observer()
        self.root_subteam = root_subteam
        self.prefix = instance_prefix
        self.attributes = attributes or {}
        self._alive = alive
        self.facts: Mapping[str, Value] = facts if facts is not None else {}
        self.depth = depth
        self.stack = BehaviorStack()
        self.inbox: asyncio.Queue[_Wake | _Ready | _Finished] = asyncio.Queue(maxsize=inbox_size)
        self._ready: set[int] = set()
        self._posted = Truths(-1, frozenset())
        self._wake_queued = False
        self.runs: dict[str, int] = {}
        self._counts: dict[tuple[tuple[str, ...], str], int] = {}
        self._version = 0
        self._truths = Truths(-1, frozenset())
        self._finished: dict[int, BaseException | None] = {}
        self._leaf: tuple[Frame, Atomic, asyncio.Task[None] | None] | None = None
        self._tg: asyncio.TaskGroup | None = None

    # -- inputs -------------------------------------------------------------------------------

    async def post(self, truths: Truths) -> None:
        """Deliver fresh condition truths; never waits.

        Truths are snapshots, so only the newest matters: it replaces any not yet read, and at
        most one wake-up sits in the inbox. The world model therefore never blocks on the kernel,
        which rules out a deadlock between the two bounded queues.
        """
        if truths.version >= self._posted.version:
            self._posted = truths
        if not self._wake_queued:
            self._wake_queued = True
            self.inbox.put_nowait(_WAKE)

    # -- Algorithm 1 --------------------------------------------------------------------------

    async def run(self) -> None:
        """Run the graph from b0 until the stack is empty."""
        try:
            await self._run()
        except BaseExceptionGroup as group:  # the TaskGroup wraps the loop's own error
            if len(group.exceptions) == 1:
                raise group.exceptions[0] from None
            raise

    async def _run(self) -> None:
        if self.conditions is None:  # everything runs inline: no tasks to own
            try:
                await self._loop()
            finally:
                await self._stop_leaf()
            return
        async with asyncio.TaskGroup() as tg:
            self._tg = tg
            try:
                await self._loop()
            finally:
                await self._stop_leaf()
                self._tg = None

    async def _loop(self) -> None:
        """Algorithm 1 proper (lines 1-9)."""
        root = self.hierarchy.members(self.root_subteam)
        self._push(self.graph[self.graph.start], self.root_subteam, root)  # lines 1-2
        while self.stack:
            await self._expand()  # line 3
            frame, error = await self._execute()  # line 4
            if isinstance(error, InteractionError):
                raise error  # a step of an interaction graph gave up
            if error is not None:
                raise TaskworkError(f"behavior {frame.name!r} failed: {error!r}") from error
            await self._terminate_from(frame)  # lines 5-9

    async def _terminate_from(self, frame: Frame) -> None:
        """Lines 4b-8: pop ``frame``'s descendants, terminate it, select what follows."""
        b = frame
        while True:
            await self._pop_to(b)  # 4b: pop the descendants, 5: then b itself
            await self._pop()
            try:
                c = await self._terminate(b)  # 6
                if c is not None:  # 7
                    self._push(self.graph[c], b.subteam, b.members)
                    return
                q = b.behavior.next  # 8a
                if not q:  # 8b: the chain ended, which terminates the parent
                    if not self.stack:
                        return
                    b = self.stack.top
                    continue
                s = await self._select(b, q)  # 8c-8d
            except _Preempted as p:
                b = p.frame
                continue
            self._push(self.graph[s], b.subteam, b.members)  # 8e
            return

    async def _expand(self) -> None:
        """Line 3: push children until the top is atomic, allocating where there are several."""
        while not self.stack.top.behavior.atomic:
            top = self.stack.top
            kids = top.behavior.children
            if len(kids) == 1:  # 3b
                self._push(self.graph[kids[0]], top.subteam, top.members)
                continue
            mine = await self._allocate(top)  # 3c
            if mine is None:
                break  # nothing for this robot under top: it waits for top to terminate
            self._push(*mine)
        top = self.stack.top
        if self.conditions is not None and top.behavior.atomic and (self._leaf is None or self._leaf[0].id != top.id):
            self._start_leaf(top)

    async def _execute(self) -> tuple[Frame, BaseException | None]:
        """Line 4: wait until a behavior on the stack terminates; the outermost one wins."""
        if self.conditions is None:
            return await self._execute_inline()
        await self._sync(None)
        while True:
            top = self.stack.top
            started = self._started(top)
            for f in self.stack:
                if (f.id != top.id or started) and self._holds("until", f.behavior):
                    return f, None
            if top.id in self._finished:
                return top, self._finished.pop(top.id)
            await self._next_event()
            if not started and self._started(top):
                await self._sync(None)  # its setup's facts are in the world model now

    def _started(self, frame: Frame) -> bool:
        """True once ``frame``'s behavior runs: its setup (if any) is done."""
        if self._leaf is None or self._leaf[0].id != frame.id:
            return True
        return frame.id in self._ready or getattr(self._leaf[1], "setup", None) is None

    async def _execute_inline(self) -> tuple[Frame, BaseException | None]:
        """Line 4 when no condition can end a behavior: run the atomic top to its end, here."""
        top = self.stack.top
        if not top.behavior.atomic:
            raise InteractionFailed("-", self.prefix, f"nothing to run under {top.name!r}")
        atomic = self._atomic(top)
        self._leaf = (top, atomic, None)
        try:
            await atomic.run()
        except asyncio.CancelledError:
            raise
        except Exception as exc:  # reported by the kernel loop, as for a task
            return top, exc
        return top, None

    async def _select(self, b: Frame, q: Sequence[str]) -> str:
        """Lines 8c-8d: wait until some next behavior is enabled, then Decide if there are several."""
        await self._sync(b)
        while True:
            for f in self.stack:
                if self._holds("until", f.behavior):
                    raise _Preempted(f)
            enabled = tuple(s for s in q if self._holds("when", self.graph[s]))
            if enabled:
                break
            await self._next_event()
        if len(q) == 1:
            return q[0]
        return await self._decide(b, enabled)

    # -- Decide / Allocate / Terminate ----------------------------------------------------------

    async def _decide(self, b: Frame, enabled: tuple[str, ...]) -> str:
        point = b.behavior.points.get("decide")
        if point is None:
            return first_enabled(enabled)
        result = await self._interact(point, b, candidates=enabled)
        if not isinstance(result, DecideResult) or result.choice not in b.behavior.next:
            raise InteractionFailed(point.protocol, "-", f"invalid decision {result!r}")
        return result.choice

    async def _allocate(self, top: Frame) -> tuple[Behavior, str, frozenset[str]] | None:
        kids = tuple(self.graph[c] for c in top.behavior.children)
        point = top.behavior.points.get("allocate")
        if point is None:
            assignment: Mapping[str, str] = allocate_by_ids(self._members(top), kids)
        else:
            result = await self._interact(point, top, children=kids)
            if not isinstance(result, AllocateResult):
                raise InteractionFailed(point.protocol, "-", f"invalid allocation {result!r}")
            assignment = result.assignment
        names = {k.name for k in kids}
        bad = {r: c for r, c in assignment.items() if c not in names}
        if bad:
            raise InteractionFailed(point.protocol if point else "default", "-", f"unknown children {bad}")
        for kid in kids:  # update the links both ways, for every child
            group = frozenset(r for r, c in assignment.items() if c == kid.name)
            if group:
                self.hierarchy.link(kid.name, self.hierarchy.name_for(group))
        child = assignment.get(self.me)
        if child is None:
            _log.warning("no child allocated to %s under %s", self.me, top.name)
            return None
        team = self.hierarchy.team_of(child)
        assert team is not None
        return self.graph[child], team, self.hierarchy.members(team)

    async def _terminate(self, b: Frame) -> str | None:
        point = b.behavior.points.get("terminate")
        if point is None:
            return None
        result = await self._interact(point, b)
        if not isinstance(result, TerminateResult):
            raise InteractionFailed(point.protocol, "-", f"invalid termination {result!r}")
        if result.next is not None and result.next not in self.graph:
            raise InteractionFailed(point.protocol, "-", f"unknown behavior {result.next!r}")
        return result.next

    async def _interact(
        self,
        point: Point,
        frame: Frame,
        *,
        candidates: tuple[str, ...] = (),
        children: tuple[Behavior, ...] = (),
    ) -> Result:
        """Run the interaction bound at ``point`` as a sub-task; apply its fallback on failure."""
        interaction = self.resolve(point.protocol)
        key = (frame.path, point.kind)
        n = self._counts[key] = self._counts.get(key, 0) + 1
        instance = f"{self.prefix}{'.'.join(frame.path)}~{point.kind}~{n}"
        if self.channels is None:
            raise InteractionFailed(point.protocol, instance, "no channel factory")
        channel = self.channels.open(frame.subteam, instance)
        ctx = InteractionContext(
            protocol=interaction.name,
            kind=point.kind,
            instance=instance,
            me=self.me,
            members=self._members(frame),
            subteam=frame.subteam,
            behavior=frame.behavior,
            channel=channel,
            state=interaction.new_state(),
            candidates=candidates,
            children=children,
            attributes=self.attributes,
            runs=dict(self.runs),
            facts=self.facts,
        )
        loop = asyncio.get_running_loop()
        t0 = loop.time()
        self.observer.interaction_started(self, ctx)
        outcome = "ok"
        token = DECISION.set(instance)
        try:
            result = await self._run_interaction(interaction, ctx)
        except InteractionError as exc:
            fallback = interaction.fallback(ctx) if interaction.fallback else None
            if fallback is None:
                self.observer.interaction_ended(self, ctx, loop.time() - t0, f"failed: {exc.reason}")
                raise
            result, outcome = fallback, f"fallback: {exc.reason}"
            ctx.result = fallback  # observers record what the fallback chose
        finally:
            DECISION.reset(token)
            channel.close()
        self.observer.interaction_ended(self, ctx, loop.time() - t0, outcome)
        return result

    async def _run_interaction(self, interaction: Interaction, ctx: InteractionContext) -> Result:
        members = sorted(ctx.members)
        sub = Control(
            interaction.graph,
            TeamHierarchy(members, {ctx.subteam: members}),
            self.me,
            resolve=self.resolve,
            atomic=lambda fr: interaction.steps[fr.name](ctx, fr),
            channels=self.channels,
            observer=self.observer,
            root_subteam=ctx.subteam,
            instance_prefix=ctx.instance + ".",
            attributes=self.attributes,
            alive=self._alive,
            facts=self.facts,
            depth=self.depth + 1,
        )
        ctx.team = sub.hierarchy
        try:
            async with asyncio.timeout(interaction.timeout):
                await sub.run()
        except TimeoutError:
            raise InteractionTimeout(
                interaction.name, ctx.instance, f"no result in {interaction.timeout:g} s"
            ) from None
        if ctx.result is None:
            raise InteractionFailed(interaction.name, ctx.instance, "the protocol ended without a result")
        return ctx.result

    # -- stack, leaf, events --------------------------------------------------------------------

    def _members(self, frame: Frame) -> frozenset[str]:
        alive = self._alive() if self._alive else None
        return frame.members & alive if alive is not None else frame.members

    def _push(self, behavior: Behavior, subteam: str, members: frozenset[str]) -> None:
        self.stack.push(behavior, subteam, members)
        self.hierarchy.link(behavior.name, subteam)
        self.runs[behavior.name] = self.runs.get(behavior.name, 0) + 1
        self.observer.stack(self, self.stack.frames)

    async def _pop(self) -> Frame:
        if self._leaf is not None and self._leaf[0].id == self.stack.top.id:
            await self._stop_leaf()
        frame = self.stack.pop()
        self._finished.pop(frame.id, None)
        self._ready.discard(frame.id)
        self.observer.stack(self, self.stack.frames)
        return frame

    async def _pop_to(self, frame: Frame) -> None:
        while self.stack and self.stack.top.id != frame.id:
            await self._pop()

    def _start_leaf(self, frame: Frame) -> None:
        assert self._tg is not None
        atomic = self._atomic(frame)
        task = self._tg.create_task(self._run_leaf(frame, atomic), name=f"behavior:{frame.name}")
        self._leaf = (frame, atomic, task)

    async def _run_leaf(self, frame: Frame, atomic: Atomic) -> None:
        error: BaseException | None = None
        try:
            setup = getattr(atomic, "setup", None)
            if setup is not None:
                await setup()
                await self.inbox.put(_Ready(frame.id))
            await atomic.run()
        except asyncio.CancelledError:
            raise
        except Exception as exc:  # a taskwork bug ends the run, reported by the kernel loop
            error = exc
        await self.inbox.put(_Finished(frame.id, error))

    async def _stop_leaf(self) -> None:
        if self._leaf is None:
            return
        frame, atomic, task = self._leaf
        self._leaf = None
        if task is not None and not task.done():
            task.cancel()
            await asyncio.wait({task}, timeout=STOP_TIMEOUT)
        if getattr(type(atomic), "stop", None) is Step.stop:
            return  # the base step's stop does nothing: skip the bounded wait
        try:
            async with asyncio.timeout(STOP_TIMEOUT):
                await atomic.stop()
        except TimeoutError:
            _log.warning("stop of %s timed out", frame.name)
        except Exception:
            _log.exception("stop of %s failed", frame.name)

    async def _sync(self, deciding: Frame | None) -> None:
        """Tell the world model the stack and wait for truths at least as new as it."""
        if self.conditions is None:
            return
        self._version += 1
        await self.conditions.stack_changed(self.stack.frames, self._version, deciding)
        while self._truths.version < self._version:
            await self._next_event()

    async def _next_event(self) -> None:
        event = await self.inbox.get()
        if isinstance(event, _Wake):
            self._wake_queued = False
            if self._posted.version >= self._truths.version:
                self._truths = self._posted
        elif isinstance(event, _Ready):
            if any(f.id == event.frame_id for f in self.stack):
                self._ready.add(event.frame_id)
        elif any(f.id == event.frame_id for f in self.stack):
            self._finished[event.frame_id] = event.error

    def _holds(self, kind: str, behavior: Behavior) -> bool:
        cond = behavior.until if kind == "until" else behavior.when
        if cond is None or self.conditions is None:
            return kind == "when"
        return (kind, behavior.name) in self._truths.holds
