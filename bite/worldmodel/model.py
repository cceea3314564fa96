"""The world-model coroutine: facts in, condition truths out, and Algorithm 2.

It runs beside the kernel and shares state with it only through bounded queues: the kernel puts
stack changes into :attr:`WorldModel.inbox` (through :meth:`stack_changed`, the kernel's
``ConditionLink``); sensors, taskwork and teammates' informs put facts there too (:meth:`offer`);
the world model answers with :class:`~bite.kernel.Truths` through the kernel's inbox.

What it watches: the termination condition of every behavior on the stack, the precondition of
every next behavior of each of them (and of the behavior whose successor is being chosen), and
the condition of every interrupt of a behavior on the stack (told in ``Truths.interrupts``; no
inform follows one: the kernel's alarm is the news).

**Algorithm 2** (focused inform): when a watched condition becomes true and a fact it reads was
set by this robot, the facts it reads are sent to the subteam responsible for the behavior on
the stack that the condition concerns, so teammates come to the same belief. Facts reported by
teammates are not echoed back.

**Algorithm 3** (helpful information, when a ``links`` view of the organization is given): for
every subteam linked to a behavior that is *not* on this robot's stack, when that behavior's
termination condition, or a precondition of one of its next behaviors, becomes true because of
what this robot sensed, the facts are sent to that subteam too, at a lower priority than
Algorithm 2's obligatory informs (``priority="low"``). In the paper's example: a follower that
sees the leader's termination condition come true tells the leader's subteam.

``inform="broadcast"`` is the baseline Algorithm 2 replaced: every fact this robot changes is sent
to the whole team at once. It exists to measure what focusing saves.

Queue policy: the inbox is bounded (1024); a fact update offered while it is full is dropped and
counted in :attr:`dropped` (sensor updates are periodic, the next one carries the news). Stack
changes wait for room.
"""

from __future__ import annotations

import asyncio
from collections.abc import Awaitable, Callable, Mapping
from dataclasses import dataclass

import structlog

from ..bus.messages import Inform
from ..kernel import WHOLE_TEAM, BehaviorGraph, Condition, Frame, Truths, Value
from .store import LOCAL, FactStore

__all__ = ["WorldModel"]

_log = structlog.get_logger("bite.worldmodel")


@dataclass(frozen=True, slots=True)
class _Stack:
    frames: tuple[Frame, ...]
    version: int
    deciding: Frame | None


@dataclass(frozen=True, slots=True)
class _Facts:
    facts: Mapping[str, Value]
    source: str


@dataclass(frozen=True, slots=True)
class _Watch:
    kind: str  # until | when | interrupt
    behavior: str
    cond: Condition
    frame: Frame  # the stack behavior the condition concerns (its subteam is informed)
    rule: int = -1  # an interrupt's index among its behavior's interrupts


class WorldModel:
    """Owns the fact store; evaluates the conditions that matter for the current stack."""

    def __init__(
        self,
        graph: BehaviorGraph,
        store: FactStore,
        me: str,
        *,
        post: Callable[[Truths], Awaitable[None]],
        inform: Callable[[str, Inform], None] | None = None,
        queue_size: int = 1024,
        mode: str = "focused",
        links: Callable[[], list[tuple[str, str]]] | None = None,
        team_of: Callable[[str], frozenset[str]] | None = None,
    ) -> None:
        if mode not in ("focused", "broadcast"):
            raise ValueError(f"inform mode must be focused or broadcast, not {mode!r}")
        self.mode = mode
        self._links = links
        self._team_of = team_of
        self.helpful = 0
        self.graph = graph
        self.store = store
        self.me = me
        self._post = post
        self._inform = inform
        self.inbox: asyncio.Queue[_Stack | _Facts] = asyncio.Queue(maxsize=queue_size)
        self.dropped = 0
        self.informs = 0
        self._version = 0
        self._watch: list[_Watch] = []
        self._holds: frozenset[tuple[str, str]] = frozenset()
        self._last_sent: dict[str, dict[str, Value]] = {}
        self._frames: tuple[Frame, ...] = ()
        self._helped: set[tuple[str, str, str]] = set()

    @property
    def facts(self) -> Mapping[str, Value]:
        """Read-only view of the current fact values."""
        return self.store.view

    async def stack_changed(self, frames: tuple[Frame, ...], version: int, deciding: Frame | None) -> None:
        """The kernel's stack changed (waits for room in the inbox)."""
        await self.inbox.put(_Stack(frames, version, deciding))

    def offer(self, facts: Mapping[str, Value], source: str = LOCAL) -> bool:
        """Offer fact values from ``source`` (``local`` or a teammate's id); False if dropped."""
        try:
            self.inbox.put_nowait(_Facts(facts, source))
        except asyncio.QueueFull:
            self.dropped += 1
            return False
        return True

    async def run(self) -> None:
        """Process the inbox until cancelled."""
        while True:
            event = await self.inbox.get()
            restack = False
            changed = False
            while True:  # take everything already queued before evaluating once
                if isinstance(event, _Stack):
                    self._restack(event)
                    restack = True
                else:
                    local: dict[str, Value] = {}
                    for name, value in event.facts.items():
                        if self.store.set(name, value, event.source):
                            changed = True
                            if event.source == LOCAL and self.store.decls[name].merge != "local":
                                local[name] = self.store.view[name]
                    if local and self.mode == "broadcast" and self._inform is not None:
                        self.informs += 1
                        self._inform(WHOLE_TEAM, Inform(sender=self.me, facts=local, reason="broadcast"))
                try:
                    event = self.inbox.get_nowait()
                except asyncio.QueueEmpty:
                    break
            if restack or changed:
                await self._evaluate(force=restack)

    def _restack(self, ev: _Stack) -> None:
        self._version = ev.version
        self._frames = ev.frames
        watch: list[_Watch] = []
        for f in ev.frames:
            if f.behavior.until is not None:
                watch.append(_Watch("until", f.name, f.behavior.until, f))
            for i, it in enumerate(f.behavior.interrupts):
                watch.append(_Watch("interrupt", f.name, it.when, f, i))
            watch += self._successors(f)
        if ev.deciding is not None:
            watch += self._successors(ev.deciding)
        self._watch = watch

    def _successors(self, f: Frame) -> list[_Watch]:
        out = []
        for s in f.behavior.next:
            cond = self.graph[s].when
            if cond is not None:
                out.append(_Watch("when", s, cond, f))
        return out

    async def _evaluate(self, *, force: bool) -> None:
        view = self.store.view
        true = [w for w in self._watch if w.cond.evaluate(view)]
        holds = frozenset((w.kind, w.behavior if w.rule < 0 else f"{w.behavior}#{w.rule}") for w in true)
        newly = [w for w in true if (w.kind, w.behavior) not in self._holds and w.rule < 0]
        if force or holds != self._holds:
            self._holds = holds
            fired = frozenset((w.behavior, w.rule) for w in true if w.rule >= 0)
            await self._post(Truths(self._version, holds, fired))
        for w in newly:
            self._algorithm2(w)
        if self._links is not None and self.mode == "focused":
            self._algorithm3(view)

    def _algorithm3(self, view: Mapping[str, Value]) -> None:
        """Helpful informs to subteams linked to behaviors this robot is not running."""
        assert self._links is not None
        mine = {f.name for f in self._frames}
        now: set[tuple[str, str, str]] = set()
        for team, name in self._links():
            if name in mine or name not in self.graph:
                continue
            b = self.graph[name]
            conds = [("until", name, b.until)] + [("when", s, self.graph[s].when) for s in b.next]
            for kind, target, cond in conds:
                if cond is None or not cond.evaluate(view):
                    continue
                key = (team, kind, target)
                now.add(key)
                if key in self._helped:
                    continue  # already told while it held
                names = sorted(n for n in cond.names if self.store.decls[n].merge != "local")
                if not names or not any(self.store.source(n) == LOCAL for n in names):
                    continue
                members = self._team_of(team) if self._team_of is not None else frozenset()
                if self.me in members:
                    continue  # its own subteam: that is Algorithm 2's job
                assert self._inform is not None
                self.helpful += 1
                self._inform(
                    team,
                    Inform(sender=self.me, facts=self.store.snapshot(names), behavior=name, reason=f"helpful-{kind}"),
                )
        self._helped = now

    def _algorithm2(self, w: _Watch) -> None:
        """Inform the subteam responsible for ``w.frame`` of the facts that made ``w`` true."""
        if self._inform is None or self.mode != "focused" or len(w.frame.members) < 2:
            return
        names = sorted(n for n in w.cond.names if self.store.decls[n].merge != "local")
        if not any(self.store.source(n) == LOCAL for n in names):
            return  # a teammate told us (no echo), or only this robot's own perception is involved
        facts = self.store.snapshot(names)
        team = w.frame.subteam
        if self._last_sent.get(team) == facts:
            return
        self._last_sent[team] = facts
        self.informs += 1
        self._inform(team, Inform(sender=self.me, facts=facts, behavior=w.behavior, reason=w.kind))
        _log.debug("inform", subteam=team, behavior=w.behavior, reason=w.kind, facts=facts)
