"""The behavior graph as a PNG, drawn with matplotlib from the same :class:`Layout` as the SVG."""

from __future__ import annotations

from pathlib import Path

from .layout import HEADER_H, LINE_H, PAD, Layout
from .svg import FILL

__all__ = ["render_png"]

_POINT_COLORS = {"decide": "#7a3b00", "allocate": "#00586b", "terminate": "#6b0057"}


def _near(x2: float, y2: float, x3: float, y3: float) -> tuple[float, float]:
    """A point 8 px before the end, along the last control line (where the arrow head starts)."""
    d = max(((x3 - x2) ** 2 + (y3 - y2) ** 2) ** 0.5, 1e-6)
    return (x3 - (x3 - x2) / d * 8, y3 - (y3 - y2) / d * 8)


def render_png(layout: Layout, path: str | Path, scale: float = 2.0) -> None:
    """Write ``layout`` to ``path`` as a PNG, ``scale`` device pixels per layout pixel.

    ImportError without matplotlib.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.colors as mcolors
    import matplotlib.pyplot as plt
    from matplotlib.patches import FancyArrowPatch, FancyBboxPatch, PathPatch
    from matplotlib.path import Path as MPath

    px = 1.0 / 96  # the layout's pixels are CSS pixels, 96 to the inch
    fig = plt.figure(figsize=(layout.width * px, layout.height * px), dpi=96)
    ax = fig.add_axes((0.0, 0.0, 1.0, 1.0))
    ax.set_xlim(0, layout.width)
    ax.set_ylim(layout.height, 0)  # SVG coordinates: y grows downwards
    ax.axis("off")
    size = 12 * 72 / 96  # the SVG's 12 px, in points
    mono = {"family": "monospace"}
    ax.text(20, 30, layout.title, fontsize=size * 1.25, fontweight="bold", va="baseline", fontdict=mono)
    for box in sorted(layout.boxes.values(), key=lambda b: b.depth):
        ax.add_patch(
            FancyBboxPatch(
                (box.x, box.y), box.w, box.h, boxstyle="round,pad=0,rounding_size=6",
                facecolor=FILL[min(box.depth, len(FILL) - 1)], edgecolor="#5b6b80",
                linewidth=1.6 if box.behavior.team else 0.9,
            )
        )  # fmt: skip
        ax.text(box.x + PAD, box.y + 16, box.name, fontsize=size * 1.08, fontweight="bold", va="baseline",
                fontdict=mono)  # fmt: skip
        y = box.y + HEADER_H + 12
        for line in box.lines:
            color = _POINT_COLORS.get(line.point, "#5c6773")
            fs = size if line.kind == "point" else size * 0.92
            ax.text(box.x + PAD, y, line.text, fontsize=fs, color=color, va="baseline", fontdict=mono)
            y += LINE_H
    for e in layout.edges:
        codes = [MPath.MOVETO] + [MPath.CURVE4] * (len(e.points) - 1)
        style = "--" if e.kind == "back" else "-"
        ax.add_patch(PathPatch(MPath(list(e.points), codes), fill=False, edgecolor="#44546a", linewidth=1.1,
                               linestyle=style))  # fmt: skip
        x3, y3 = e.points[-1]
        x2, y2 = next((p for p in reversed(e.points[:-1]) if p != e.points[-1]), (x3 - 1, y3))
        ax.add_patch(FancyArrowPatch(_near(x2, y2, x3, y3), (x3, y3), arrowstyle="-|>",
                                     mutation_scale=10, color="#44546a", linewidth=0))  # fmt: skip
    if layout.teams:
        where = {t.name: t for t in layout.teams}
        left, top = min(t.x for t in layout.teams), min(t.y for t in layout.teams)
        ax.text(left, top - 10, "organization", fontsize=size * 1.08, fontweight="bold", fontdict=mono)
        for p, c in layout.team_edges:
            a, b = where[p], where[c]
            ax.plot([a.x + a.w / 2, b.x + b.w / 2], [a.y + a.h, b.y], color="#8a97a8", linewidth=1.0)
        for t in layout.teams:
            fill = t.color if t.color and mcolors.is_color_like(t.color) else "white"
            ax.add_patch(
                FancyBboxPatch((t.x, t.y), t.w, t.h, boxstyle="round,pad=0,rounding_size=12",
                               facecolor=mcolors.to_rgba(fill, 0.35 if t.color else 1.0), edgecolor="#5b6b80")
            )  # fmt: skip
            ax.text(t.x + t.w / 2, t.y + 17, t.label or t.name, fontsize=size, ha="center", va="baseline",
                    fontdict=mono)  # fmt: skip
    fig.savefig(str(path), dpi=96 * scale, facecolor="white")
    plt.close(fig)
