"""A layered layout of a team's behavior graph and organization hierarchy, in pixels.

Behaviors that share a parent form one *region*: its chains run left to right, one column per
layer (the longest path along sequential edges from the region's heads, back edges set aside).
A behavior with children is a box that holds its own region, so decomposition shows as nesting.
Each box lists the points bound at the behavior with their labels and protocols (as the team's
configuration binds them) and its conditions. The organization hierarchy (the whole team,
declared subteams, one singleton per robot) is drawn as a tree to the right of the graph.

Text is sized for a monospace font, so the layout needs no font metrics; every renderer (SVG,
PNG) draws the same :class:`Layout`.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from typing import Literal

from ..kernel import Behavior, BehaviorGraph, TeamHierarchy
from ..kernel.hierarchy import WHOLE_TEAM
from ..spec import Team

__all__ = ["Box", "Edge", "Layout", "Line", "TeamBox", "css_id", "layout_team"]

CHAR_W = 7.3  # px per character of 12 px monospace
TITLE_W = 8.2  # px per character of the 13 px bold title
LINE_H = 16.0
HEADER_H = 22.0
PAD = 10.0
GAP_X = 46.0
GAP_Y = 18.0
MARGIN = 20.0

LineKind = Literal["point", "condition", "taskwork"]
EdgeKind = Literal["next", "self", "back"]


def css_id(name: str) -> str:
    """``name`` made safe for an SVG id or class (behavior names already are)."""
    return re.sub(r"[^A-Za-z0-9_-]", "_", name)


@dataclass(frozen=True, slots=True)
class Line:
    """One line of text inside a box: a bound point, a condition or the taskwork."""

    kind: LineKind
    text: str
    point: str = ""  # decide | allocate | terminate, for point lines
    label: str = ""


@dataclass
class Box:
    """A behavior, placed: ``x, y`` is its top-left corner; ``depth`` its nesting level."""

    name: str
    behavior: Behavior
    lines: list[Line]
    x: float = 0.0
    y: float = 0.0
    w: float = 0.0
    h: float = 0.0
    depth: int = 0
    layer: int = 0
    inner: list[str] = field(default_factory=list)  # boxes directly inside this one

    @property
    def composite(self) -> bool:
        """True when the behavior has children (its box holds their region)."""
        return bool(self.behavior.children)


@dataclass(frozen=True, slots=True)
class Edge:
    """A sequential edge: ``kind`` is next (forward), self (a loop) or back (to an earlier layer)."""

    source: str
    target: str
    kind: EdgeKind
    points: tuple[tuple[float, float], ...]  # cubic Béziers: start, then (control, control, end) each


@dataclass
class TeamBox:
    """A subteam of the organization hierarchy, placed."""

    name: str
    members: tuple[str, ...]
    robot: bool
    label: str = ""
    x: float = 0.0
    y: float = 0.0
    w: float = 0.0
    h: float = 26.0
    color: str | None = None


@dataclass
class Layout:
    """Everything a renderer draws."""

    title: str
    width: float
    height: float
    boxes: dict[str, Box]
    edges: list[Edge]
    teams: list[TeamBox]
    team_edges: list[tuple[str, str]]
    top: list[str]  # boxes of the top-level region


def _lines(b: Behavior) -> list[Line]:
    out = []
    for kind, p in b.points.items():
        label = f" [{p.label}]" if p.label else ""
        out.append(Line("point", f"{kind}{label}: {p.protocol}", kind, p.label or ""))
    if b.when is not None:
        out.append(Line("condition", f"when {b.when}"))
    if b.until is not None:
        out.append(Line("condition", f"until {b.until}"))
    if b.taskwork:
        out.append(Line("taskwork", b.taskwork.rsplit(":", 1)[-1]))
    if b.subteam:
        out.append(Line("condition", f"run by subteam {b.subteam}"))
    for it in b.interrupts:
        out.append(Line("condition", f"interrupt {it.when} -> {it.do} ({it.resume})"))
    return out


class _Builder:
    def __init__(self, graph: BehaviorGraph) -> None:
        self.graph = graph
        self.boxes: dict[str, Box] = {}
        self.edges: list[Edge] = []

    def region(self, heads: list[str]) -> list[str]:
        """The behaviors on the chains from ``heads`` that no other region holds yet."""
        members: list[str] = []
        todo = list(heads)
        while todo:
            name = todo.pop(0)
            if name in self.boxes or name not in self.graph:
                continue
            self.boxes[name] = Box(name, self.graph[name], _lines(self.graph[name]))
            members.append(name)
            todo.extend(self.graph[name].next)
        return members

    def layers(self, members: list[str], heads: list[str]) -> dict[str, int]:
        """Longest-path layers along forward edges (edges back into the DFS path are ignored)."""
        inside = set(members)
        forward: dict[str, list[str]] = {m: [] for m in members}
        state: dict[str, int] = {}

        def visit(start: str) -> None:
            stack = [(start, iter(self.graph[start].next))]
            state[start] = 1
            while stack:
                node, it = stack[-1]
                nxt = next(it, None)
                if nxt is None:
                    state[node] = 2
                    stack.pop()
                elif nxt in inside and state.get(nxt) != 1:
                    forward[node].append(nxt)
                    if nxt not in state:
                        state[nxt] = 1
                        stack.append((nxt, iter(self.graph[nxt].next)))

        for h in [*heads, *members]:
            if h in inside and h not in state:
                visit(h)
        layer = dict.fromkeys(members, 0)
        for _ in range(len(members)):  # relax: a DAG settles within len(members) rounds
            changed = False
            for m in members:
                for n in forward[m]:
                    if layer[n] < layer[m] + 1:
                        layer[n] = layer[m] + 1
                        changed = True
            if not changed:
                break
        return layer

    def measure(self, heads: list[str], depth: int) -> tuple[list[str], float, float]:
        """Lay out one region relative to (0, 0); returns its boxes and size."""
        members = self.region(heads)
        layer = self.layers(members, heads)
        for m in members:
            box = self.boxes[m]
            box.depth, box.layer = depth, layer[m]
            text_w = max([len(m) * TITLE_W, *(len(li.text) * CHAR_W for li in box.lines)]) + 2 * PAD
            text_h = HEADER_H + len(box.lines) * LINE_H + PAD / 2
            if box.composite:
                box.inner, iw, ih = self.measure(list(box.behavior.children), depth + 1)
                box.w, box.h = max(text_w, iw + 2 * PAD), text_h + ih + PAD
            else:
                box.w, box.h = max(text_w, 120.0), text_h
        columns: dict[int, list[str]] = {}
        for m in members:
            columns.setdefault(layer[m], []).append(m)
        heights = {k: sum(self.boxes[m].h for m in col) + GAP_Y * (len(col) - 1) for k, col in columns.items()}
        height = max(heights.values(), default=0.0)
        x = 0.0
        for k in sorted(columns):
            col = columns[k]
            y = (height - heights[k]) / 2
            for m in col:
                self.boxes[m].x, self.boxes[m].y = x, y
                y += self.boxes[m].h + GAP_Y
            x += max(self.boxes[m].w for m in col) + GAP_X
        return members, max(x - GAP_X, 0.0), height

    def place(self, names: list[str], dx: float, dy: float) -> None:
        """Turn region-relative positions into absolute ones (recursively)."""
        for m in names:
            box = self.boxes[m]
            box.x += dx
            box.y += dy
            if box.composite:
                self.place(box.inner, box.x + PAD, box.y + HEADER_H + len(box.lines) * LINE_H + PAD / 2)

    def route(self) -> None:
        """Sequential edges as cubic Béziers between placed boxes."""
        for name, box in self.boxes.items():
            for target in box.behavior.next:
                t = self.boxes.get(target)
                if t is None:
                    continue
                if target == name:
                    x0, y0 = min(box.x + 2 * PAD + len(name) * TITLE_W + 8, box.x + box.w - 30), box.y
                    pts = ((x0, y0), (x0 - 8, y0 - 28), (x0 + 30, y0 - 28), (x0 + 22, y0))
                    self.edges.append(Edge(name, target, "self", pts))
                elif t.layer > box.layer + 1:  # skips a layer: up, over its region, and down
                    parent = self.graph.parent(name)
                    high = min(b.y for n, b in self.boxes.items() if self.graph.parent(n) == parent) - 34
                    self.edges.append(Edge(name, target, "next", _over(box, t, high)))
                elif t.layer > box.layer:
                    s = (box.x + box.w, box.y + box.h / 2)
                    e = (t.x, t.y + t.h / 2)
                    mid = (s[0] + e[0]) / 2
                    self.edges.append(Edge(name, target, "next", (s, (mid, s[1]), (mid, e[1]), e)))
                else:
                    s = (box.x + box.w / 2, box.y + box.h)
                    e = (t.x + t.w / 2, t.y + t.h)
                    low = max(s[1], e[1]) + 34
                    self.edges.append(Edge(name, target, "back", (s, (s[0], low), (e[0], low), e)))


def _over(a: Box, b: Box, high: float) -> tuple[tuple[float, float], ...]:
    """A path from the top of ``a`` up to ``high``, across, and down onto the top of ``b``."""
    x0, x1, r = a.x + a.w * 0.6, b.x + b.w * 0.4, 12.0
    return (
        (x0, a.y),
        (x0, a.y), (x0, high + r), (x0, high + r),
        (x0, high), (x0, high), (x0 + r, high),
        (x0 + r, high), (x1 - r, high), (x1 - r, high),
        (x1, high), (x1, high), (x1, high + r),
        (x1, high + r), (x1, b.y), (x1, b.y),
    )  # fmt: skip


def _hierarchy(team: Team, left: float, top: float) -> tuple[list[TeamBox], list[tuple[str, str]], float, float]:
    h: TeamHierarchy = team.hierarchy()
    colors = {r.id: r.color for r in team.spec.robots}
    depth: dict[str, int] = {WHOLE_TEAM: 0}
    order = [WHOLE_TEAM]
    for name in order:  # breadth first; a subteam sits one row below its deepest parent
        for child in h.children(name):
            depth[child] = max(depth.get(child, 0), depth[name] + 1)
            if child not in order:
                order.append(child)
    rows: dict[int, list[TeamBox]] = {}
    for name in order:
        members = tuple(sorted(h.members(name)))
        robot = name in h.robots
        text = name if robot or name == WHOLE_TEAM else f"{name} {{{', '.join(members)}}}"
        box = TeamBox(name, members, robot, text, w=max(len(text) * CHAR_W + 2 * PAD, 34.0), color=colors.get(name))
        rows.setdefault(depth[name], []).append(box)
    width = max((sum(b.w for b in row) + 12 * (len(row) - 1) for row in rows.values()), default=0.0)
    width = max(width, len("organization") * TITLE_W)
    y = top + HEADER_H
    for k in sorted(rows):
        row = rows[k]
        x = left + (width - (sum(b.w for b in row) + 12 * (len(row) - 1))) / 2
        for b in row:
            b.x, b.y = x, y
            x += b.w + 12
        y += 26 + 34
    boxes = [b for k in sorted(rows) for b in rows[k]]
    edges = [(p, c) for p in order for c in h.children(p)]
    return boxes, edges, width, y - 34 - top


def layout_team(team: Team) -> Layout:
    """The placed graph and hierarchy of ``team`` under its configuration."""
    graph = team.graph
    b = _Builder(graph)
    heads = [graph.start, *(n for n in graph.behaviors if graph.parent(n) is None and n != graph.start)]
    top, w, h = b.measure(heads, 0)
    title_h = 30.0
    b.place(top, MARGIN, MARGIN + title_h + 50)  # room above for self loops
    # behaviors on no region (unreachable, a parent's chain only) still get drawn, below
    rest = [n for n in graph.behaviors if n not in b.boxes]
    if rest:
        more, w2, h2 = b.measure(rest, 0)
        b.place(more, MARGIN, MARGIN + title_h + 50 + h + 60)
        top += more
        w, h = max(w, w2), h + 60 + h2
    b.route()
    left = MARGIN + w + 2 * GAP_X
    teams, team_edges, tw, th = _hierarchy(team, left, MARGIN + title_h + 50)
    config = team.configuration or "as written"
    title = f"{team.spec.mission}: behavior graph (configuration {config})"
    width = left + tw + MARGIN
    below = 50.0 if any(e.kind == "back" for e in b.edges) else 10.0
    height = MARGIN + title_h + 50 + max(h, th) + below + MARGIN
    return Layout(title, width, height, b.boxes, b.edges, teams, team_edges, top)
