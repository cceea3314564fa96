"""Small graphs for kernel tests: a fake condition link and scripted atomic behaviors."""

from __future__ import annotations

import asyncio
from collections.abc import Awaitable, Callable
from typing import Any

from bite.interactions import Library
from bite.kernel import (
    Behavior,
    BehaviorGraph,
    Control,
    Frame,
    Inbox,
    Observer,
    Point,
    TeamHierarchy,
    Truths,
    parse_condition,
)

from memory import MemoryNet


class Results(Observer):
    """What each member committed at the top level, and how (its outcome)."""

    def __init__(self) -> None:
        self.results: dict[str, object] = {}

    def interaction_ended(self, control, ctx, seconds, outcome) -> None:  # type: ignore[no-untyped-def]
        if control.depth == 0:
            self.results[control.me] = (ctx.result, outcome)


def point_control(protocol: str, team: list[str], robot: str, bus: Any, observer: Observer, **kw: Any) -> Control:
    """``robot``'s Control over ``bus`` for the smallest graph with one point bound to
    ``protocol`` (the benchmarks' :func:`~bench.decisions.point_graph`), behaviors ending at once."""
    from bench.decisions import Instant, point_graph

    kw.setdefault("resolve", Library())
    return Control(
        point_graph(protocol),
        TeamHierarchy(team),
        robot,
        atomic=Instant,
        channels=bus,
        observer=observer,
        alive=bus.alive,
        **kw,
    )


def B(name: str, **kw: Any) -> Behavior:
    """A behavior with conditions given as text and points as {kind: protocol}."""
    for field in ("when", "until"):
        if isinstance(kw.get(field), str):
            kw[field] = parse_condition(kw[field])
    if "points" in kw:
        kw["points"] = {k: Point(k, v) for k, v in kw["points"].items()}
    for field in ("next", "children"):
        if field in kw:
            kw[field] = tuple(kw[field])
    return Behavior(name, **kw)


class Facts:
    """A stand-in world model: holds facts, evaluates the stack's conditions, posts Truths.

    It owns the kernel's inbox (as the agent assembly creates it first), so the kernel is built
    with ``conditions=facts, inbox=facts.inbox`` and nothing is patched afterwards.
    """

    def __init__(self, graph: BehaviorGraph, **values: Any) -> None:
        self.graph = graph
        self.values: dict[str, Any] = dict(values)
        self.inbox = Inbox()
        self.frames: tuple[Frame, ...] = ()
        self.deciding: Frame | None = None
        self.version = 0
        self.changes = 0
        self.deciding_seen = asyncio.Event()

    async def stack_changed(self, frames: tuple[Frame, ...], version: int, deciding: Frame | None) -> None:
        self.frames, self.version, self.deciding = frames, version, deciding
        self.changes += 1
        if deciding is not None:
            self.deciding_seen.set()
        await self.publish()

    async def publish(self) -> None:
        holds = set()
        fired = {
            (f.name, i)
            for f in self.frames
            for i, it in enumerate(f.behavior.interrupts)
            if it.when.evaluate(self.values)
        }
        watched = [*self.frames, *([self.deciding] if self.deciding else [])]
        for f in watched:
            if f.behavior.until is not None and f.behavior.until.evaluate(self.values):
                holds.add(("until", f.name))
            for s in f.behavior.next:
                when = self.graph[s].when
                if when is not None and when.evaluate(self.values):
                    holds.add(("when", s))
        await self.inbox.post(Truths(self.version, frozenset(holds), frozenset(fired)))

    async def set(self, **values: Any) -> None:
        self.values.update(values)
        await self.publish()


Script = Callable[[Frame, "Recorder"], Awaitable[None]]


class Recorder:
    """Runs scripted atomics and records what happened, per robot."""

    def __init__(self, scripts: dict[str, Script] | None = None) -> None:
        self.scripts = scripts or {}
        self.events: list[tuple[str, str, str]] = []
        self._started: dict[tuple[str, str], asyncio.Event] = {}

    def _event(self, robot: str, name: str) -> asyncio.Event:
        return self._started.setdefault((robot, name), asyncio.Event())

    async def started(self, robot: str, name: str) -> None:
        """Wait until ``robot`` has started behavior ``name``."""
        await self._event(robot, name).wait()

    def atomic(self, robot: str) -> Callable[[Frame], Any]:
        rec = self

        class _Atomic:
            def __init__(self, frame: Frame) -> None:
                self.frame = frame

            async def run(self) -> None:
                rec.events.append((robot, "run", self.frame.name))
                rec._event(robot, self.frame.name).set()
                script = rec.scripts.get(self.frame.name)
                if script is None:
                    return
                await script(self.frame, rec)

            async def stop(self) -> None:
                rec.events.append((robot, "stop", self.frame.name))

        return _Atomic

    def ran(self, robot: str) -> list[str]:
        return [b for r, e, b in self.events if r == robot and e == "run"]


async def forever(frame: Frame, rec: Recorder) -> None:
    await asyncio.Event().wait()


def controls(
    graph: BehaviorGraph,
    robots: list[str],
    rec: Recorder,
    net: MemoryNet | None = None,
    *,
    team: list[str] | None = None,
    attributes: dict[str, dict[str, Any]] | None = None,
    **kw: Any,
) -> list[Control]:
    """One Control per robot in ``robots``; the hierarchy holds ``team`` (default: ``robots``)."""
    net = net or MemoryNet(team or robots)
    lib = Library()
    return [
        Control(
            graph,
            TeamHierarchy(team or robots),
            r,
            resolve=lib,
            atomic=rec.atomic(r),
            channels=net.factory(r),
            alive=lambda: frozenset(net.alive_set),
            attributes=attributes,
            **kw,
        )
        for r in robots
    ]


async def settle(rounds: int = 50) -> None:
    """Let every ready task run (yields to the loop; no time passes)."""
    for _ in range(rounds):
        await asyncio.sleep(0)
