"""The behavior graph as Mermaid flowchart text (renders on GitHub, GitLab and mermaid.live).

Behaviors with children are subgraphs holding their chains; each node lists its bound points
(label and protocol) and conditions; sequential edges are arrows (self loops included). The
organization hierarchy is a subgraph of its own. Node ids are prefixed (``b_``, ``t_``) so that
no behavior name collides with a Mermaid keyword such as ``end``.
"""

from __future__ import annotations

from ..kernel.hierarchy import WHOLE_TEAM
from ..spec import Team
from .layout import Box, Layout, css_id

__all__ = ["render_mermaid"]


def _label(box: Box) -> str:
    texts = [line.text for line in box.lines if line.kind != "taskwork"]
    safe = [t.replace('"', "#quot;").replace("<", "#lt;").replace(">", "#gt;") for t in texts]
    return "<br/>".join([f"<b>{box.name}</b>", *safe])


def _emit(layout: Layout, names: list[str], indent: str, out: list[str]) -> None:
    for name in names:
        box = layout.boxes[name]
        nid = f"b_{css_id(name)}"
        if box.composite:
            out.append(f'{indent}subgraph {nid}["{_label(box)}"]')
            out.append(f"{indent}  direction LR")
            _emit(layout, box.inner, indent + "  ", out)
            out.append(f"{indent}end")
        else:
            out.append(f'{indent}{nid}["{_label(box)}"]')


def render_mermaid(layout: Layout, team: Team) -> str:
    """Mermaid ``flowchart`` text of ``layout`` (and ``team``'s hierarchy)."""
    out = ["---", f"title: {layout.title}", "---", "flowchart LR"]
    _emit(layout, layout.top, "  ", out)
    for e in layout.edges:
        arrow = "-.->" if e.kind == "back" else "-->"
        out.append(f"  b_{css_id(e.source)} {arrow} b_{css_id(e.target)}")
    if layout.teams:
        out.append('  subgraph organization["organization"]')
        out.append("    direction TB")
        for t in layout.teams:
            shape = f'(["{t.label or t.name}"])' if t.robot or t.name == WHOLE_TEAM else f'("{t.label}")'
            out.append(f"    t_{css_id(t.name)}{shape}")
        for p, c in layout.team_edges:
            out.append(f"    t_{css_id(p)} --- t_{css_id(c)}")
        out.append("  end")
    for name, box in layout.boxes.items():
        if box.behavior.team:
            out.append(f"  class b_{css_id(name)} team")
    out.append("  classDef team stroke-width:2px")
    return "\n".join(out) + "\n"
