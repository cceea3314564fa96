"""The behavior graph ⟨B, S, V, b0⟩ as the kernel runs it.

Behaviors are vertices; ``next`` holds the sequential edges S (alternatives: a choice point when
there are several), ``children`` the decomposition edges V (heads of complementary execution
chains: an allocation point when there are several). Every behavior belongs to at most one
parent: the behavior whose chain it is on. The graph is built from a validated spec (or, for
interaction behaviors, from Python) and never changes while it runs.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field, replace
from functools import cached_property
from typing import Literal

from .conditions import Condition, Value

PointKind = Literal["decide", "allocate", "terminate"]
POINT_KINDS: tuple[PointKind, ...] = ("decide", "allocate", "terminate")

__all__ = ["POINT_KINDS", "RESUMES", "Behavior", "BehaviorGraph", "Interrupt", "Point", "PointKind", "Resume"]

Resume = Literal["next", "restart", "abort"]
RESUMES: tuple[Resume, ...] = ("next", "restart", "abort")


@dataclass(frozen=True, slots=True)
class Point:
    """An interaction bound to one point of a behavior: the protocol's name and the point's label."""

    kind: PointKind
    protocol: str
    label: str | None = None

    @property
    def name(self) -> str:
        """The label if the point has one, else ``<behavior>.<kind>`` is used by callers."""
        return self.label or self.kind


@dataclass(frozen=True, slots=True)
class Interrupt:
    """An emergency on a team behavior: when ``when`` holds in one member's world model, that
    member leaves the behavior at once and its subteam runs ``do``; then ``resume`` says what
    follows (the behavior's successors, the behavior again, or the mission fails)."""

    when: Condition
    do: str
    resume: Resume = "next"


@dataclass(frozen=True)
class Behavior:
    """One vertex of the graph. ``taskwork`` names the code of an atomic behavior."""

    name: str
    team: bool = False
    when: Condition | None = None
    until: Condition | None = None
    next: tuple[str, ...] = ()
    children: tuple[str, ...] = ()
    points: Mapping[PointKind, Point] = field(default_factory=dict)
    taskwork: str | None = None
    params: Mapping[str, Value] = field(default_factory=dict)
    members: int | None = None  # at most this many robots when allocated (None: no limit)
    interrupts: tuple[Interrupt, ...] = ()  # emergencies that preempt this team behavior
    subteam: str | None = None  # as a child: run by this subteam of the organization (not allocated)

    @cached_property
    def atomic(self) -> bool:
        """True when the behavior has no children (it is executed by taskwork or a step)."""
        return not self.children


class BehaviorGraph:
    """Behaviors by name, the start behavior b0, and each behavior's parent."""

    def __init__(self, behaviors: Iterable[Behavior], start: str) -> None:
        self.behaviors: dict[str, Behavior] = {b.name: b for b in behaviors}
        if start not in self.behaviors:
            raise KeyError(f"start behavior {start!r} is not in the graph")
        self.start = start
        self._parent: dict[str, str | None] = {}
        self._assign_parent(start, None)
        for b in list(self.behaviors.values()):
            for child in b.children:
                self._assign_parent(child, b.name)
        self.bound = frozenset(  # behaviors with a child bound to a subteam of the organization
            b.name
            for b in self.behaviors.values()
            if any(getattr(self.behaviors.get(c), "subteam", None) for c in b.children)
        )

    def _assign_parent(self, head: str, parent: str | None) -> None:
        todo = [head]
        while todo:
            name = todo.pop()
            if name in self._parent or name not in self.behaviors:
                continue
            self._parent[name] = parent
            todo.extend(self.behaviors[name].next)

    def __getitem__(self, name: str) -> Behavior:
        return self.behaviors[name]

    def __contains__(self, name: object) -> bool:
        return name in self.behaviors

    def parent(self, name: str) -> str | None:
        """The behavior whose execution chain ``name`` is on (None at the top level)."""
        return self._parent.get(name)

    def points(self) -> list[tuple[Behavior, Point]]:
        """Every bound point, in declaration order."""
        return [(b, p) for b in self.behaviors.values() for p in b.points.values()]

    def protocols(self) -> set[str]:
        """Names of every interaction bound somewhere in the graph."""
        return {p.protocol for _, p in self.points()}

    def rebind(self, bindings: Mapping[str, str]) -> BehaviorGraph:
        """A copy whose labelled points use other protocols (a named configuration)."""
        out = []
        for b in self.behaviors.values():
            points = {
                k: Point(k, bindings.get(p.label, p.protocol) if p.label else p.protocol, p.label)
                for k, p in b.points.items()
            }
            out.append(replace(b, points=points))
        return BehaviorGraph(out, self.start)
