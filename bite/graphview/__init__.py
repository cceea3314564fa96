"""Pictures of a team: the behavior graph with its points and protocols, and the hierarchy.

:func:`layout_team` places everything once; :func:`render_svg` (no dependencies),
:func:`render_mermaid` (text) and :func:`render_png` (matplotlib) draw it. :func:`write_graph`
picks the renderer from the file's suffix, as ``bite graph -o FILE`` does.
"""

from __future__ import annotations

from pathlib import Path

from ..errors import BiteError
from ..spec import Team
from .layout import Box, Edge, Layout, TeamBox, css_id, layout_team
from .mermaid import render_mermaid
from .png import render_png
from .svg import render_svg

__all__ = [
    "FORMATS",
    "Box",
    "Edge",
    "GraphFormatError",
    "Layout",
    "TeamBox",
    "css_id",
    "graph_svg",
    "layout_team",
    "render_mermaid",
    "render_png",
    "render_svg",
    "write_graph",
]

FORMATS = (".svg", ".png", ".mmd")


class GraphFormatError(BiteError):
    """The output file's suffix names no format ``bite graph`` writes."""


def graph_svg(team: Team) -> str:
    """The SVG text of ``team``'s graph (what the monitor shows)."""
    return render_svg(layout_team(team))


def write_graph(team: Team, path: str | Path) -> Path:
    """Write ``team``'s graph to ``path`` as SVG, PNG or Mermaid, by suffix; return the path.

    :class:`GraphFormatError` for another suffix; ImportError for a PNG without matplotlib.
    """
    out = Path(path)
    suffix = out.suffix.lower()
    if suffix not in FORMATS:
        raise GraphFormatError(f"cannot write {out.name!r}: the file must end in {', '.join(FORMATS)}")
    layout = layout_team(team)
    if suffix == ".svg":
        out.write_text(render_svg(layout), encoding="utf-8")
    elif suffix == ".mmd":
        out.write_text(render_mermaid(layout, team), encoding="utf-8")
    else:
        render_png(layout, out)
    return out
