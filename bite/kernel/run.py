"""Algorithm 1 (CONTROL) over a behavior stack, and the interaction runs nested in it.

:class:`GraphRun` is the stack machinery both kinds of run share, exactly as the paper states
the algorithm:

1-2. push b0;
3.   expand: push the single child, or ``Allocate`` among several children;
4.   execute every behavior on the stack concurrently until the first terminates (its termination
     condition holds, or its atomic code returns), and pop its descendants;
5-7. pop it and ``Terminate`` (which may return a new child for the same parent);
8.   else ``Decide`` among its next behaviors whose preconditions hold; no next behavior means the
     chain ended, which terminates the parent (back to 5);
9.   repeat while the stack is not empty.

How line 4 executes is what tells the two runs apart, and it is one strategy, a :class:`Line4`
the run is given (start a behavior, wait for the first to terminate, stop one, say which next
behaviors are enabled). A task graph (:class:`~bite.kernel.control.Control`) runs each atomic
behavior as a task and sleeps on its inbox until a condition or the behavior ends it. An
interaction's graph (:class:`InteractionRun`, line 4 :class:`Steps`) has no condition link, so
nothing but the running step can end a behavior: steps are awaited where they stand, the same
semantics with fewer hops; a graph that is one chain of steps (SF8's cast then tally, a one-step
rule) is run step after step without the stack at all.

Each Decide / Allocate / Terminate runs the interaction bound at the point as an
:class:`InteractionRun` over the interaction's own graph, created from this run's
:class:`~bite.kernel.interfaces.Collaborators` in one call; a failed interaction falls back to its local
rule when it has one.

Errors: user code that raises (taskwork, a protocol step) never leaves as a raw exception. In a
task graph it ends the run with :class:`TaskworkError`; inside an interaction it is that
protocol's failure (:class:`InteractionFailed`, logged with its traceback), so the protocol's
fallback runs. Cancellation stops the running atomic behavior and propagates.
"""

from __future__ import annotations

import asyncio
from collections.abc import Awaitable, Callable, Mapping, Sequence
from dataclasses import replace
from typing import TYPE_CHECKING, Protocol

import structlog

from .errors import InteractionError, InteractionFailed, InteractionTimeout, InterruptAbort, origin
from .graph import Behavior, BehaviorGraph, Point
from .hierarchy import WHOLE_TEAM, TeamHierarchy
from .inline import bounded
from .interaction import (
    AllocateResult,
    Channel,
    DecideResult,
    Interaction,
    InteractionContext,
    Result,
    Step,
    TerminateResult,
)
from .interfaces import DECISION, Collaborators, Observer, Resolver
from .rules import allocate_by_ids, first_enabled
from .stack import BehaviorStack, Frame

if TYPE_CHECKING:
    from .interfaces import Atomic
    from .preempt import Alarm

__all__ = ["GraphRun", "InteractionRun", "Line4", "Steps", "invalid"]

_log = structlog.get_logger("bite.kernel")


class Reexpand(Exception):
    """Raised by line 4 to pop back to ``frame`` and expand it again (its allocation re-runs)."""

    def __init__(self, frame: Frame) -> None:
        self.frame = frame


class _Silent:
    """The channel of an interaction that declares it does not talk (``talks=False``): nothing
    is opened on the bus for it; sending is that protocol's failure."""

    def __init__(
        self, protocol: str, me: str, instance: str, alive: Callable[[], frozenset[str]] | None, members: frozenset[str]
    ) -> None:
        self.protocol = protocol
        self.me = me
        self.instance = instance
        self._alive = alive
        self._members = members

    async def send(self, message: object) -> None:
        raise InteractionFailed(self.protocol, self.instance, "sent a message but declares talks=False")

    async def send_to(self, member: str, message: object) -> None:
        await self.send(message)

    def expect(self, kind: type[object], senders: set[str]) -> None:
        pass

    async def receive(self) -> object:
        await asyncio.Event().wait()  # nothing ever comes; the interaction's timeout ends it
        raise AssertionError("unreachable")

    def alive(self) -> frozenset[str]:
        return self._alive() if self._alive is not None else self._members

    def close(self) -> None:
        pass


class Preempted(Exception):
    """Raised by :meth:`Line4.enabled`: a behavior further up the stack terminated while a
    successor was being chosen (the run goes on terminating ``frame``)."""

    def __init__(self, frame: Frame) -> None:
        self.frame = frame


class Line4(Protocol):
    """How line 4 of Algorithm 1 executes in one run: the one thing the runs do differently.

    The run calls ``begin(top)`` when an atomic behavior is on top of the stack, expanded (start
    it if it runs on its own; never waits); :meth:`execute` to wait until a behavior on the stack
    terminates; ``await end(frame)`` when a frame leaves the stack (stop its behavior if it is the
    running one); :meth:`enabled` when the successors of a behavior that terminated are chosen
    (lines 8c-8d). A line 4 whose behaviors neither start nor stop on their own (an
    interaction's steps run where they stand) has ``begin`` and ``end`` None; one with
    ``watches`` False holds no condition and counts every precondition as met, so the run takes
    the successors without asking.
    """

    @property
    def watches(self) -> bool: ...

    @property
    def begin(self) -> Callable[[Frame], None] | None: ...

    @property
    def end(self) -> Callable[[Frame], Awaitable[None]] | None: ...

    async def execute(self) -> Frame:
        """Wait until a behavior on the stack terminates; return it."""
        ...

    async def enabled(self, b: Frame, q: Sequence[str]) -> tuple[str, ...]:
        """Which of ``q`` (``b``'s next behaviors) are enabled, waiting until one is; raises
        :class:`Preempted` if a behavior further up terminates meanwhile."""
        ...


def invalid(result: Result | None, ctx: InteractionContext, graph: BehaviorGraph, team: frozenset[str]) -> str:
    """Why ``result`` cannot be committed at ``ctx``'s point ("" when it can).

    A decision names one of the point's next behaviors; an allocation gives robots of the point's
    subteam (``team``, alive or not: members' views of who is alive may differ) only children of
    the point, each child within its ``members`` cap; a termination names a behavior of the graph,
    or none.
    """
    b = ctx.behavior
    if ctx.kind == "decide":
        if not isinstance(result, DecideResult):
            return f"{result!r} is not a decision"
        return "" if result.choice in b.next else f"{result.choice!r} is not a next behavior of {b.name!r}"
    if ctx.kind == "allocate":
        if not isinstance(result, AllocateResult):
            return f"{result!r} is not an allocation"
        kids = {k.name: k for k in ctx.children}
        assigned = result.assignment
        counts: dict[str, int] = {}  # robots per child named
        for c in assigned.values():
            counts[c] = counts.get(c, 0) + 1
        if not kids.keys() >= counts.keys():
            unknown = sorted(c for c in assigned.values() if c not in kids)
            return f"{', '.join(unknown)} not children of {b.name!r}"
        if not team.issuperset(assigned):
            strangers = sorted(set(assigned) - team)
            return f"{', '.join(strangers)} not members of {ctx.subteam}"
        for name, kid in kids.items():
            n = counts.get(name, 0)
            if kid.members is not None and n > kid.members:
                return f"{n} robots for {name!r}, whose cap is {kid.members}"
        return ""
    if not isinstance(result, TerminateResult):
        return f"{result!r} is not a termination"
    return "" if result.next is None or result.next in graph else f"unknown behavior {result.next!r}"


class GraphRun:
    """One robot's run of one behavior graph: the stack, Algorithm 1, and the points.

    How line 4 executes is the run's :attr:`line4` (a :class:`Line4`), set by the subclass
    before :meth:`_loop` runs.
    """

    line4: Line4

    def __init__(
        self,
        graph: BehaviorGraph,
        hierarchy: TeamHierarchy,
        me: str,
        services: Collaborators,
        *,
        root_subteam: str = WHOLE_TEAM,
        instance_prefix: str = "",
        depth: int = 0,
    ) -> None:
        self.graph = graph
        self.hierarchy = hierarchy
        self.me = me
        self.services = services
        self.root_subteam = root_subteam
        self.prefix = instance_prefix
        self.depth = depth
        self.stack = BehaviorStack()
        self._frames = self.stack.live  # read on every step of the loop
        self.runs: dict[str, int] = {}
        self._handling: dict[int, tuple[Frame, Alarm]] = {}  # a handler's frame id -> what it interrupted
        self._counts: dict[tuple[tuple[str, ...], str], tuple[int, str]] = {}  # instances opened, key base
        self._kids: dict[str, tuple[Behavior, ...]] = {}  # each behavior's children (the graph never changes)
        listens = services.listens  # observer snapshots only when someone listens
        self._watch_stack = listens.stack if depth == 0 else listens.nested_stack
        self._watch_nested_stack = listens.nested_stack
        self._watch_interactions = listens.interactions if depth == 0 else listens.nested_interactions

    @property
    def observer(self) -> Observer:
        """The observer of this run and the runs nested in it."""
        return self.services.observer

    @property
    def resolve(self) -> Resolver:
        """How protocol names become interactions (replaceable before the run starts)."""
        return self.services.resolve

    @resolve.setter
    def resolve(self, resolve: Resolver) -> None:
        self.services = replace(self.services, resolve=resolve)

    async def run(self) -> None:
        """Run the graph from b0 until the stack is empty."""
        raise NotImplementedError

    async def _loop(self) -> None:
        """Algorithm 1 proper (lines 1-9)."""
        root = self.hierarchy.members(self.root_subteam)
        self._push(self.graph[self.graph.start], self.root_subteam, root)  # lines 1-2
        await self._steps()

    async def _steps(self) -> None:
        """Lines 3-9, until the stack is empty."""
        frames = self._frames
        while frames:
            await self._expand()  # line 3
            try:
                frame = await self.line4.execute()  # line 4
            except Reexpand as r:  # a teammate under r.frame was lost: its children are allocated anew
                await self._pop_to(r.frame)
                _log.warning("reallocating", behavior=r.frame.name, among=sorted(self._members(r.frame)))
                continue
            await self._terminate_from(frame)  # lines 5-9

    # -- Algorithm 1, lines 3-9 -----------------------------------------------------------------

    async def _terminate_from(self, frame: Frame) -> None:
        """Lines 4b-8: pop ``frame``'s descendants, terminate it, select what follows."""
        b = frame
        frames = self._frames
        while True:
            if frames[-1] is not b:
                await self._pop_to(b)  # 4b: pop the descendants, 5: then b itself
            await self._pop()
            try:
                handled = self._handling.pop(b.id, None) if self._handling else None
                if handled is not None:  # an interrupt's handler ended: its resume says what follows
                    resumed = self._resume(*handled)
                    if resumed is None:
                        return
                    b = resumed  # next: as if the interrupted behavior had terminated (no terminate point)
                elif "terminate" in b.behavior.points:
                    c = await self._terminate(b)  # 6
                    if c is not None:  # 7
                        self._push(self.graph[c], b.subteam, b.members)
                        return
                q = b.behavior.next  # 8a
                if not q:  # 8b: the chain ended, which terminates the parent
                    if not frames:
                        return
                    b = frames[-1]
                    continue
                if len(q) == 1 and not self.line4.watches:  # 8c-8d: the only one, enabled (nothing holds)
                    s = q[0]
                else:
                    s = await self._select(b, q)  # 8c-8d
            except Preempted as p:
                b = p.frame
                continue
            self._push(self.graph[s], b.subteam, b.members)  # 8e
            return

    async def _expand(self) -> None:
        """Line 3: push children until the top is atomic, allocating where there are several."""
        frames = self._frames
        top = frames[-1]
        while not top.behavior.atomic:
            kids = top.behavior.children
            if len(kids) == 1:  # 3b
                self._push(self.graph[kids[0]], top.subteam, top.members)
            else:
                mine = await self._allocate(top)  # 3c
                if mine is None:
                    return  # nothing for this robot under top: it waits for top to terminate
                self._push(*mine)
            top = frames[-1]
        begin = self.line4.begin
        if begin is not None:
            begin(top)

    async def _select(self, b: Frame, q: Sequence[str]) -> str:
        """Lines 8c-8d: wait until some next behavior is enabled, then Decide if there are several."""
        line4 = self.line4
        enabled = await line4.enabled(b, q) if line4.watches else tuple(q)
        if len(q) == 1:
            return q[0]
        return await self._decide(b, enabled)

    # -- Decide / Allocate / Terminate ----------------------------------------------------------

    async def _decide(self, b: Frame, enabled: tuple[str, ...]) -> str:
        point = b.behavior.points.get("decide")
        if point is None:
            return first_enabled(enabled)
        result = await self._interact(point, b, candidates=enabled)
        assert isinstance(result, DecideResult)  # checked by _interact
        return result.choice

    async def _allocate(self, top: Frame) -> tuple[Behavior, str, frozenset[str]] | None:
        """Line 3c: this robot's child of ``top`` (with its subteam), or None if it has none.

        A child bound to a subteam of the organization (``subteam:``) is run by that subteam's
        members among ``top``'s: no protocol is asked; the others are allocated among the rest."""
        kids = self._kids.get(top.name)
        if kids is None:
            kids = self._kids[top.name] = tuple(self.graph[c] for c in top.behavior.children)
        point = top.behavior.points.get("allocate")
        members = self._members(top)
        assignment: Mapping[str, str]
        fixed: dict[str, str] = {}
        free = kids
        if top.name in self.graph.bound:
            for k in kids:
                if k.subteam is not None:
                    fixed.update(dict.fromkeys(sorted(self.hierarchy.members(k.subteam) & members), k.name))
            free = tuple(k for k in kids if k.subteam is None)
            members = members - fixed.keys()
        if not free or not members:
            assignment = fixed
        elif point is None:
            assignment = {**fixed, **allocate_by_ids(members, free)}
        else:
            result = await self._interact(point, top, children=free, members=members)
            assert isinstance(result, AllocateResult)  # checked by _interact
            assignment = {**fixed, **result.assignment} if fixed else result.assignment
        groups: dict[str, list[str]] = {}
        for r, c in assignment.items():
            groups.setdefault(c, []).append(r)
        for kid in kids:  # update the links both ways, for every child
            group = groups.get(kid.name)
            if group:
                self.hierarchy.link(kid.name, self.hierarchy.name_for(group))
        child = assignment.get(self.me)
        if child is None:
            _log.warning("no_child_allocated", robot=self.me, parent=top.name)
            return None
        team = self.hierarchy.team_of(child)
        assert team is not None
        return self.graph[child], team, self.hierarchy.members(team)

    async def _terminate(self, b: Frame) -> str | None:
        point = b.behavior.points.get("terminate")
        if point is None:
            return None
        result = await self._interact(point, b)
        assert isinstance(result, TerminateResult)  # checked by _interact
        return result.next

    async def _interact(
        self,
        point: Point,
        frame: Frame,
        *,
        candidates: tuple[str, ...] = (),
        children: tuple[Behavior, ...] = (),
        members: frozenset[str] | None = None,
    ) -> Result:
        """Run the interaction bound at ``point`` as a sub-task (among ``members``, by default the
        frame's alive members); apply its fallback on failure."""
        svc = self.services
        interaction = svc.resolve(point.protocol)
        key = (frame.path, point.kind)
        n, base = self._counts.get(key) or (0, f"{self.prefix}{'.'.join(frame.path)}~{point.kind}~")
        self._counts[key] = (n + 1, base)
        instance = f"{base}{n + 1}"
        if members is None:
            members = self._members(frame)
        channel: Channel
        if not interaction.talks:  # cheap: nothing opened on the bus for a protocol that sends nothing
            channel = _Silent(interaction.name, self.me, instance, svc.alive, members)
        elif svc.channels is None:
            raise InteractionFailed(point.protocol, instance, "no channel factory")
        else:
            channel = svc.channels.open(frame.subteam, instance)
        ctx = InteractionContext(
            protocol=interaction.name,
            kind=point.kind,
            instance=instance,
            me=self.me,
            members=members,
            subteam=frame.subteam,
            behavior=frame.behavior,
            channel=channel,
            state=interaction.new_state(),
            candidates=candidates,
            children=children,
            attributes=svc.attributes,
            runs=dict(self.runs),
            facts=svc.facts,
        )
        watch = self._watch_interactions
        t0 = 0.0
        if watch:
            t0 = asyncio.get_running_loop().time()
            svc.observer.interaction_started(self, ctx)
        outcome = "ok"
        token = DECISION.set(instance)
        try:
            if interaction.chain and not self._watch_nested_stack:  # steps in a row: no stack needed
                result = await InteractionRun.in_place(interaction, ctx)
            else:
                result = await InteractionRun(interaction, ctx, svc, depth=self.depth + 1).run()
            wrong = invalid(result, ctx, self.graph, frame.members)
            if wrong:  # a bug, or a forged or stale message the protocol adopted
                raise InteractionFailed(interaction.name, instance, f"invalid result: {wrong}")
        except asyncio.CancelledError:  # preempted (an interrupt) or stopped: nothing is committed
            if watch:
                svc.observer.interaction_ended(self, ctx, asyncio.get_running_loop().time() - t0, "failed: cancelled")
            raise
        except InteractionError as exc:
            fallback = interaction.fallback(ctx) if interaction.fallback else None
            if fallback is not None and invalid(fallback, ctx, self.graph, frame.members):
                fallback = None
            if fallback is None:
                if watch:
                    svc.observer.interaction_ended(
                        self, ctx, asyncio.get_running_loop().time() - t0, f"failed: {exc.reason}"
                    )
                raise
            result, outcome = fallback, f"fallback: {exc.reason}"
            ctx.result = fallback  # observers record what the fallback chose
        finally:
            DECISION.reset(token)
            channel.close()
            if ctx.rejected:
                self._absorb(ctx)
        if watch:
            svc.observer.interaction_ended(self, ctx, asyncio.get_running_loop().time() - t0, outcome)
        return result

    def _absorb(self, ctx: InteractionContext) -> None:
        """An interaction nested in this run ended (an interaction's run passes its rejections up)."""

    def _resume(self, frame: Frame, alarm: Alarm) -> Frame | None:
        """The handler of ``alarm`` (which preempted ``frame``) ended: ``restart`` pushes ``frame``'s
        behavior again (None: nothing more to do); ``next`` gives ``frame``, whose successors the
        loop then selects; ``abort`` raises :class:`InterruptAbort`."""
        if alarm.resume == "abort":
            raise InterruptAbort(
                f"interrupt of {alarm.behavior!r} detected by {alarm.cause}: ran {alarm.handler!r}, then resume: abort"
            )
        if alarm.resume == "restart":
            self._push(frame.behavior, frame.subteam, frame.members)
            return None
        return frame

    def _entered(self, frame: Frame) -> None:
        """``frame``'s behavior, which has interrupts, was just pushed (a task run numbers it)."""

    # -- the stack ------------------------------------------------------------------------------

    def _members(self, frame: Frame) -> frozenset[str]:
        alive = self.services.alive() if self.services.alive else None
        if alive is None or frame.members <= alive:
            return frame.members  # everyone alive: the same set, none built
        return frame.members & alive

    def _push(self, behavior: Behavior, subteam: str, members: frozenset[str]) -> None:
        self.stack.push(behavior, subteam, members)
        name = behavior.name
        self.hierarchy.link(name, subteam)
        runs = self.runs
        runs[name] = runs.get(name, 0) + 1
        if behavior.interrupts:
            self._entered(self._frames[-1])
        if self._watch_stack:
            self.services.observer.stack(self, self.stack.frames)

    async def _pop(self) -> Frame:
        """Take the top frame off the stack, its behavior stopped if it has one that runs."""
        end = self.line4.end
        if end is not None:
            await end(self._frames[-1])
        frame = self.stack.pop()
        if self._watch_stack:
            self.services.observer.stack(self, self.stack.frames)
        return frame

    async def _pop_to(self, frame: Frame) -> None:
        frames = self._frames
        while frames and frames[-1].id != frame.id:
            await self._pop()


class InteractionRun(GraphRun):
    """An interaction's graph, run for one decision instance: its steps are awaited inline.

    Nothing but the running step can end a behavior here (an interaction's graph has no condition
    link), so each atomic step runs to its end where it stands (line 4 is :class:`Steps`). The
    whole run is bounded by the interaction's timeout. :meth:`in_place` runs a graph that is one
    chain of steps the same way without building the run.
    """

    def __init__(
        self, interaction: Interaction, ctx: InteractionContext, services: Collaborators, *, depth: int
    ) -> None:
        members = sorted(ctx.members)
        super().__init__(
            interaction.graph,
            TeamHierarchy(members, {ctx.subteam: ctx.members}),
            ctx.me,
            services,
            root_subteam=ctx.subteam,
            instance_prefix=ctx.instance + ".",
            depth=depth,
        )
        self.interaction = interaction
        self.ctx = ctx
        self.line4: Steps = Steps(self.stack, interaction, ctx)
        ctx.team = self.hierarchy

    async def run(self) -> Result:  # type: ignore[override]
        """The protocol's result; :class:`InteractionError` if it cannot give one in time.

        A timeout cancels the step under way, which is then stopped.
        """
        i, ctx = self.interaction, self.ctx
        try:  # not bounded(): a run that waits again and again would resume through its wrapper each time
            async with asyncio.timeout(i.timeout):
                await self._loop()
        except TimeoutError:
            raise InteractionTimeout(i.name, ctx.instance, f"no result in {i.timeout:g} s") from None
        if ctx.result is None:
            raise InteractionFailed(i.name, ctx.instance, "the protocol ended without a result")
        return ctx.result

    @staticmethod
    async def in_place(interaction: Interaction, ctx: InteractionContext) -> Result:
        """Run an interaction whose graph is a chain of atomic steps (:attr:`Interaction.chain`:
        SF1's and SF2's rules, computed on the spot, SF8's cast then tally) as :meth:`run` would
        run it (its hierarchy, each step's frame and link, the steps in order under one timeout,
        the same errors, a cancelled step stopped), without the stack of a nested run."""
        team = TeamHierarchy(sorted(ctx.members), {ctx.subteam: ctx.members})
        ctx.team = team

        async def steps() -> None:
            graph, subteam, members = interaction.graph, ctx.subteam, ctx.members
            for name in interaction.chain:
                team.link(name, subteam)
                await run_step(interaction, ctx, Frame(graph[name], subteam, members, (name,)))

        if not await bounded(steps(), interaction.timeout):
            raise InteractionTimeout(interaction.name, ctx.instance, f"no result in {interaction.timeout:g} s")
        if ctx.result is None:
            raise InteractionFailed(interaction.name, ctx.instance, "the protocol ended without a result")
        return ctx.result

    def _absorb(self, ctx: InteractionContext) -> None:
        for why, n in ctx.rejected.items():  # the task's decision counts what its sub-protocols dropped
            self.ctx.rejected[why] = self.ctx.rejected.get(why, 0) + n


class Steps:
    """Line 4 of an interaction's run: the step on top runs to its end where it stands.

    Nothing starts on its own and nothing holds: every next behavior is enabled at once. It
    holds the run's stack, protocol and context, not the run (no reference cycle: a finished
    run is freed at once, not left to the cyclic collector).
    """

    __slots__ = ("_ctx", "_interaction", "_stack")
    watches = False
    begin = None  # a step starts when executed, where it stands
    end = None  # and has ended by the time its frame leaves

    def __init__(self, stack: BehaviorStack, interaction: Interaction, ctx: InteractionContext) -> None:
        self._stack = stack
        self._interaction = interaction
        self._ctx = ctx

    async def enabled(self, b: Frame, q: Sequence[str]) -> tuple[str, ...]:
        return tuple(q)

    async def execute(self) -> Frame:
        top = self._stack.top
        if not top.behavior.atomic:
            raise InteractionFailed(self._interaction.name, self._ctx.instance, f"nothing to run under {top.name!r}")
        await run_step(self._interaction, self._ctx, top)
        return top


async def run_step(interaction: Interaction, ctx: InteractionContext, frame: Frame) -> None:
    """Build and run the step of ``frame``: a step that raises (or cannot be built) is the
    protocol's failure; a cancelled one (a timeout) is stopped, and the cancellation goes on."""
    try:
        step = interaction.steps[frame.name](ctx, frame)
    except Exception as exc:
        raise _unbuilt(interaction, ctx, frame, exc) from exc
    try:
        await step.run()
    except (asyncio.CancelledError, InteractionError):
        await _stop_step(interaction, step)
        raise
    except Exception as exc:  # a bug in a step is the protocol's failure: its fallback runs
        raise _step_failed(interaction, ctx, frame, exc) from exc


def _unbuilt(interaction: Interaction, ctx: InteractionContext, frame: Frame, exc: Exception) -> InteractionFailed:
    """A step whose class raised when built: the protocol's failure."""
    return InteractionFailed(
        interaction.name,
        ctx.instance,
        f"step {frame.name!r} could not be built: {type(exc).__name__}: {exc} ({origin(exc)})",
    )


def _step_failed(interaction: Interaction, ctx: InteractionContext, frame: Frame, exc: Exception) -> InteractionFailed:
    """A bug in a step is the protocol's failure (logged with its traceback): its fallback runs."""
    _log.error("protocol_step_failed", protocol=interaction.name, step=frame.name, exc_info=exc)
    return InteractionFailed(
        interaction.name,
        ctx.instance,
        f"step {frame.name!r} raised {type(exc).__name__}: {exc} ({origin(exc)})",
    )


async def _stop_step(interaction: Interaction, step: Atomic) -> None:
    if getattr(type(step), "stop", None) is Step.stop:
        return  # the base step's stop does nothing
    try:
        await step.stop()
    except Exception as exc:
        _log.warning("protocol_step_stop_failed", protocol=interaction.name, exc_info=exc)
