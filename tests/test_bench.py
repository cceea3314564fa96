"""The benchmarks run (quick mode) and write their JSON; no timing is asserted here."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from conftest import ROOT

pytestmark = pytest.mark.slow


def test_quick_benchmarks_run_and_write_json(tmp_path: Path) -> None:
    """`python -m bench --quick` runs every benchmark once and writes results.json with each section."""
    result = subprocess.run(
        [sys.executable, "-m", "bench", "--quick", "--out", str(tmp_path)],
        capture_output=True, text=True, timeout=240, cwd=ROOT,
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    data = json.loads((tmp_path / "results.json").read_text())
    assert {"machine", "separate", "decisions", "kernel", "inform", "footprint"} <= set(data)
    assert data["machine"]["cores"] >= 1
    sep = data["separate"][0]  # one process per agent: each protocol beside its own pattern's floor
    assert sep["n"] == 3 and {"a2a", "call", "SF8", "SF3", "SF6", "S1", "S2"} <= set(sep)
    assert sep["SF3"]["team_rx"] <= sep["a2a"]["team_rx"] and sep["SF6"]["team_rx"] <= sep["a2a"]["team_rx"]
    assert sep["S1"]["team_rx"] <= 3 * 3 + 3  # ballots go to the caller alone (receptions by all agents)
    assert {"over_floor_p50", "cpu_ms_per_agent", "loop_ms_per_agent", "state_rx"} <= set(sep["SF8"])
    assert sep["bus"]["team_rx"] == sep["a2a"]["team_rx"]  # SF8's round through the bus alone: the same receptions
    # the floor is also timed to its done reaching each member's loop, and SF8 divided by that
    assert sep["a2a"]["p50_on_loop_ms"] > 0 and sep["SF8"]["over_floor_on_loop_p50"] > 0
    row = data["decisions"]["latency"][0]
    assert row["n"] == 3 and {"a2a", "call", "SF8", "S1", "S2", "SF1"} <= set(row)
    called = [m for m in data["decisions"]["messages"] if m["protocol"] == "S1"]
    assert called[0]["by_type"] == {"s1.call": 1.0, "s1.ballot": 2.0, "s1.result": 1.0}
    assert {m["protocol"] for m in data["decisions"]["messages"]} >= {
        "SF3",
        "SF4",
        "SF5",
        "SF6",
        "SF7",
        "SF9",
        "S2",
        "S3",
    }
    assert data["inform"]["focused"]["bytes"] > 0 and data["inform"]["broadcast"]["bytes"] > 0
    assert data["footprint"]["one"]["rss_mb_per_agent"] > 0
    assert "1. Decisions among separate processes" in result.stdout


def test_the_put_bench_shows_a_publisher_puts_nothing_no_one_hears() -> None:
    """bench.puts: every put under a subscribed key arrives; a publisher's under an unheard key goes nowhere."""
    from bench.puts import run

    rows = {name: received for name, _, received in run(puts=5, idle_ms=1.0)}
    assert rows["Session.put, subscribed key"] == "5 of 5" and rows["publisher, subscribed key"] == "5 of 5"
    assert rows["publisher, key no one subscribes to"] == "0 of 5"


def test_the_phase_split_accounts_for_each_slot_and_counts_calls() -> None:
    """bench.separate --phases: each measured slot is split into phases (none beyond the slot), calls counted."""
    from bench.phases import PHASES
    from bench.separate import run_team

    r = run_team(3, 4, warm=2, only=["a2a", "SF8"], phases=True)
    split = r["phases"]
    assert set(split) == {"a2a", "SF8"}
    sf8 = split["SF8"]
    assert sf8["slot"] > 0 and sf8["put"] > 0 and sf8["receive"] > 0 and sf8["telemetry"] > 0
    assert 0 <= sum(sf8[p] for p in PHASES) <= sf8["slot"] and sf8["rest"] >= 0
    assert sf8["calls"] > split["a2a"]["calls"] > 0  # the kernel's calls beside the floor's
    assert split["a2a"]["telemetry"] == 0  # the floor has no kernel: nothing observes it
    assert split["a2a"]["put"] < sf8["put"]  # it puts on zenoh itself (a heartbeat state may fall in a slot)


def test_the_squads_spec_has_a_squad_of_five_per_five_robots(tmp_path: Path) -> None:
    """bench.squads: N robots make N / 5 squads, each with 3 SF8 votes and S3; other sizes are refused."""
    from bench.squads import squads_spec, write_squads
    from bite.spec import load_team

    team = load_team(write_squads(tmp_path, 15))
    b = team.graph.behaviors
    assert len(team.robots) == 15 and b["squads"].children == ("squad_0", "squad_1", "squad_2")
    assert b["squads"].points["allocate"].protocol == "SF2"
    assert b["squads"].next == ("linger",) and not b["linger"].team  # nothing team-wide after the squads
    for j in range(3):
        assert b[f"squad_{j}"].members == 5 and b[f"squad_{j}"].points["terminate"].protocol == "S3"
        votes = [n for n, x in b.items() if n.endswith(f"_{j}") and "decide" in x.points]
        assert len(votes) == 5 and {b[n].points["decide"].protocol for n in votes} == {"SF8"}  # 3 on any path
    with pytest.raises(ValueError, match="multiple of 5"):
        squads_spec(7)


def test_the_scale_bench_runs_and_counts_what_a_squad_member_receives(tmp_path: Path) -> None:
    """`python -m bench.scale --quick`: every robot done; a lone squad's member receives exactly its
    4 teammates' 3 votes and S3 dones (16 team messages) and one decision record per decision;
    N = 5 is given over N = 10."""
    result = subprocess.run(
        [sys.executable, "-m", "bench.scale", "--quick", "--out", str(tmp_path)],
        capture_output=True, text=True, timeout=120, cwd=ROOT,
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    runs = json.loads((tmp_path / "scale.json").read_text())["runs"]
    assert [(r["n"], r["kind"], r["done"]) for r in runs] == [(5, "in-process", 5), (10, "in-process", 10)]
    assert runs[0]["received"] == 16.0 and runs[1]["received"] > runs[0]["received"]
    # the commits of its 3 votes and S3 from the member before it in the ring, in one message or a
    # few (a lone squad's allocation chooses nothing: no interaction, no commit)
    assert 1.0 <= runs[0]["received_commits"] <= 4.0 and runs[0]["cpu_ms_per_decision"] > 0
    assert set(runs[0]["over_10"]) == {
        *("received", "received_states", "received_commits", "cpu_ms_per_decision", "decide_s"),
    }
    assert "Scale: the squads spec" in result.stdout
