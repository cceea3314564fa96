"""bite graph: the layout, the SVG's stable ids, Mermaid text, the PNG, and the command's exit codes."""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

import pytest
from typer.testing import CliRunner

from bite.graphview import GraphFormatError, layout_team, render_mermaid, render_svg, write_graph
from bite.spec import load_team
from bite_cli.main import app

from conftest import FORMATION

NS = {"s": "http://www.w3.org/2000/svg"}


def svg_of(config: str | None = None) -> ET.Element:
    return ET.fromstring(render_svg(layout_team(load_team(FORMATION, config))))


def test_every_behavior_is_a_box_with_a_stable_id_nested_in_its_parent() -> None:
    """Each behavior is <g id="b-NAME">; a child's box lies inside its parent's box."""
    team = load_team(FORMATION)
    layout = layout_team(team)
    root = ET.fromstring(render_svg(layout))
    groups = {g.get("id"): g for g in root.iterfind(".//s:g", NS) if "behavior" in g.get("class", "").split()}
    assert set(groups) == {f"b-{n}" for n in team.graph.behaviors}
    assert "composite" in groups["b-walk_t"].get("class", "") and "atomic" in groups["b-lead_t"].get("class", "")
    for name, b in team.graph.behaviors.items():
        for child in b.children:
            p, c = layout.boxes[name], layout.boxes[child]
            assert p.x < c.x and c.x + c.w < p.x + p.w and p.y < c.y and c.y + c.h < p.y + p.h, (name, child)
    # chains run left to right: search_t before walk_t, triangle before column
    assert layout.boxes["search_t"].x + layout.boxes["search_t"].w < layout.boxes["walk_t"].x
    assert layout.boxes["triangle"].x + layout.boxes["triangle"].w < layout.boxes["column"].x


def point(root: ET.Element, behavior: str, kind: str) -> str:
    """The text of ``behavior``'s ``kind`` point in an SVG."""
    g = root.find(f".//s:g[@id='b-{behavior}']", NS)
    assert g is not None
    t = g.find(f"s:text[@data-point='{kind}']", NS)
    assert t is not None
    return t.text or ""


def test_points_show_label_and_the_configured_protocol() -> None:
    """Configuration 5 rebinds the labelled points: the SVG shows SF8, SF9 and SF3 with their labels."""
    root = svg_of("5")
    assert point(root, "get_ready", "decide") == "decide [a]: SF8"
    assert point(root, "search_t", "decide") == "decide [b]: SF9"
    assert point(root, "walk_t", "allocate") == "allocate [d]: SF3"
    assert point(root, "triangle", "terminate") == "terminate: S3"  # unlabelled: the same in every configuration
    assert point(svg_of("1"), "get_ready", "decide") == "decide [a]: SF1"


def test_sequential_edges_and_the_hierarchy_are_drawn() -> None:
    """Every next edge is a path with source and target (self loops too); the hierarchy has team and robots."""
    team = load_team(FORMATION)
    root = svg_of()
    edges = {(p.get("data-source"), p.get("data-target"), p.get("class")) for p in root.iterfind(".//s:path", NS)}
    edges = {e for e in edges if e[0]}
    want = {(b.name, n) for b in team.graph.behaviors.values() for n in b.next}
    assert {(s, t) for s, t, _ in edges} == want
    assert ("triangle", "triangle", "edge edge-self") in edges
    subteams = {g.get("data-subteam") for g in root.iterfind(".//s:g", NS) if g.get("data-subteam")}
    assert subteams == {"team", "a", "b", "c"}


def test_mermaid_nests_composites_and_names_protocols() -> None:
    """The Mermaid text has a subgraph per composite, the points' protocols and every edge."""
    team = load_team(FORMATION, "market")
    text = render_mermaid(layout_team(team), team)
    assert text.splitlines()[3] == "flowchart LR"
    assert 'subgraph b_walk_t["<b>walk_t</b><br/>allocate [d]: S2' in text
    assert "b_get_ready --> b_triangle" in text and "b_triangle --> b_triangle" in text
    assert "t_team --- t_a" in text
    assert "progress #lt; 3000" in text  # no raw "<" that Mermaid would read as HTML


def test_write_graph_picks_the_format_by_suffix(tmp_path: Path) -> None:
    """.svg, .mmd and .png are written (the PNG is a real PNG); another suffix is refused."""
    team = load_team(FORMATION)
    assert write_graph(team, tmp_path / "g.svg").read_text().startswith("<svg")
    assert write_graph(team, tmp_path / "g.mmd").read_text().startswith("---")
    png = write_graph(team, tmp_path / "g.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000
    with pytest.raises(GraphFormatError, match="must end in"):
        write_graph(team, tmp_path / "g.pdf")


def test_bite_graph_command_exit_codes(tmp_path: Path) -> None:
    """bite graph writes the file (exit 0), refuses a bad suffix or config (exit 2)."""
    runner = CliRunner()
    out = tmp_path / "f.svg"
    ok = runner.invoke(app, ["graph", str(FORMATION), "--config", "vote", "-o", str(out)])
    assert ok.exit_code == 0 and "configuration vote" in ok.output
    assert "decide [a]: S1" in out.read_text()
    bad = runner.invoke(app, ["graph", str(FORMATION), "-o", str(tmp_path / "f.gif")])
    assert bad.exit_code == 2 and "must end in .svg, .png, .mmd" in bad.output
    unknown = runner.invoke(app, ["graph", str(FORMATION), "--config", "nope", "-o", str(out)])
    assert unknown.exit_code == 2


def test_the_docs_picture_is_current() -> None:
    """docs/formation-graph.svg is what bite graph draws for the example today."""
    docs = FORMATION.parent.parent.parent / "docs" / "formation-graph.svg"
    assert docs.read_text() == render_svg(layout_team(load_team(FORMATION)))
