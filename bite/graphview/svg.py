"""The behavior graph as a standalone SVG document, written by hand from a :class:`Layout`.

Every element a monitor may want to find has a stable id and classes:

- ``<g id="b-<behavior>" class="behavior atomic|composite [team]" data-behavior="...">`` holds
  the box (``rect.box``), the title and the lines; a point's line is
  ``text.point.point-<kind>`` with ``data-label``;
- sequential edges are ``path.edge.edge-next|edge-self|edge-back`` with ``data-source`` and
  ``data-target``;
- ``<g id="t-<subteam>" class="subteam [robot]" data-subteam="...">`` for the hierarchy.

The styles are inline (one ``<style>`` element), so the file looks the same opened on its own or
inlined into the monitor's page, which restyles ``.active`` boxes.
"""

from __future__ import annotations

from xml.sax.saxutils import escape, quoteattr

from .layout import CHAR_W, HEADER_H, LINE_H, PAD, Box, Layout, css_id

__all__ = ["STYLE", "render_svg"]

FILL = ("#f7f9fc", "#eaf0f8", "#dde6f3", "#d0dcee")

STYLE = """
.bite-graph text { font-family: ui-monospace, 'DejaVu Sans Mono', monospace; font-size: 12px; fill: #1d2733; }
.bite-graph .title { font-size: 15px; font-weight: bold; }
.bite-graph .name { font-size: 13px; font-weight: bold; }
.bite-graph .box { stroke: #5b6b80; stroke-width: 1.2; }
.bite-graph .team > .box { stroke-width: 2; }
.bite-graph .point { fill: #7a3b00; }
.bite-graph .point-allocate { fill: #00586b; }
.bite-graph .point-terminate { fill: #6b0057; }
.bite-graph .condition, .bite-graph .taskwork { fill: #5c6773; font-size: 11px; }
.bite-graph .edge { fill: none; stroke: #44546a; stroke-width: 1.4; }
.bite-graph .edge-back { stroke-dasharray: 5 3; }
.bite-graph .subteam rect { fill: #fff; stroke: #5b6b80; }
.bite-graph .tree { stroke: #8a97a8; stroke-width: 1.2; }
.bite-graph .active > .box { stroke: #d1495b; stroke-width: 3; }
.bite-graph .current > .box { fill: #ffe8cc; }
"""


def _f(v: float) -> str:
    return f"{v:.1f}".rstrip("0").rstrip(".")


def _text(x: float, y: float, text: str, cls: str, extra: str = "") -> str:
    return f'<text x="{_f(x)}" y="{_f(y)}" class="{cls}"{extra}>{escape(text)}</text>'


def _box(box: Box) -> list[str]:
    b = box.behavior
    classes = ["behavior", "composite" if box.composite else "atomic", *(["team"] if b.team else [])]
    out = [
        f'<g id="b-{css_id(box.name)}" class="{" ".join(classes)}" data-behavior={quoteattr(box.name)}>',
        f'<rect class="box" x="{_f(box.x)}" y="{_f(box.y)}" width="{_f(box.w)}" height="{_f(box.h)}" '
        f'rx="6" fill="{FILL[min(box.depth, len(FILL) - 1)]}"/>',
        _text(box.x + PAD, box.y + 16, box.name, "name"),
    ]
    y = box.y + HEADER_H + 12
    for line in box.lines:
        if line.kind == "point":
            extra = f" data-point={quoteattr(line.point)} data-label={quoteattr(line.label)}"
            out.append(_text(box.x + PAD, y, line.text, f"point point-{line.point}", extra))
        else:
            out.append(_text(box.x + PAD, y, line.text, line.kind))
        y += LINE_H
    out.append("</g>")
    return out


def render_svg(layout: Layout) -> str:
    """The SVG text of ``layout``."""
    w, h = layout.width, layout.height
    out = [
        f'<svg xmlns="http://www.w3.org/2000/svg" class="bite-graph" width="{_f(w)}" height="{_f(h)}" '
        f'viewBox="0 0 {_f(w)} {_f(h)}">',
        f"<title>{escape(layout.title)}</title>",
        f"<style>{STYLE}</style>",
        '<defs><marker id="arrow" viewBox="0 0 10 10" refX="9" refY="5" markerWidth="7" markerHeight="7" '
        'orient="auto-start-reverse"><path d="M0,0 L10,5 L0,10 z" fill="#44546a"/></marker></defs>',
        '<rect width="100%" height="100%" fill="#ffffff"/>',
        _text(20, 30, layout.title, "title"),
        '<g class="behaviors">',
    ]
    # outer boxes first, so that nested boxes are drawn on top of their parent
    for box in sorted(layout.boxes.values(), key=lambda b: b.depth):
        out += _box(box)
    out.append("</g>")
    out.append('<g class="edges">')
    for e in layout.edges:
        (x0, y0), rest = e.points[0], e.points[1:]
        curves = " ".join(
            "C" + " ".join(f"{_f(x)},{_f(y)}" for x, y in rest[i : i + 3]) for i in range(0, len(rest), 3)
        )
        d = f"M{_f(x0)},{_f(y0)} {curves}"
        out.append(
            f'<path class="edge edge-{e.kind}" d="{d}" marker-end="url(#arrow)" '
            f"data-source={quoteattr(e.source)} data-target={quoteattr(e.target)}/>"
        )
    out.append("</g>")
    if layout.teams:
        left = min(t.x for t in layout.teams)
        top = min(t.y for t in layout.teams)
        out.append('<g class="organization">')
        out.append(_text(left, top - 10, "organization", "name"))
        where = {t.name: t for t in layout.teams}
        for p, c in layout.team_edges:
            a, b = where[p], where[c]
            out.append(
                f'<line class="tree" x1="{_f(a.x + a.w / 2)}" y1="{_f(a.y + a.h)}" '
                f'x2="{_f(b.x + b.w / 2)}" y2="{_f(b.y)}"/>'
            )
        for t in layout.teams:
            label = t.label or t.name
            cls = "subteam robot" if t.robot else "subteam"
            style = f' style="fill:{escape(t.color)};fill-opacity:0.35"' if t.color else ""
            out.append(f'<g id="t-{css_id(t.name)}" class="{cls}" data-subteam={quoteattr(t.name)}>')
            out.append(f'<rect x="{_f(t.x)}" y="{_f(t.y)}" width="{_f(t.w)}" height="{_f(t.h)}" rx="13"{style}/>')
            out.append(_text(t.x + (t.w - len(label) * CHAR_W) / 2, t.y + 17, label, "subteam-name"))
            out.append("</g>")
        out.append("</g>")
    out.append("</svg>")
    return "\n".join(out) + "\n"
