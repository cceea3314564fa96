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
    assert {"machine", "decisions", "kernel", "inform", "footprint"} <= set(data)
    assert data["machine"]["cores"] >= 1
    row = data["decisions"]["latency"][0]
    assert row["n"] == 3 and {"floor", "SF8", "SF1"} <= set(row)
    votes = [m for m in data["decisions"]["messages"] if m["protocol"] == "SF8"]
    assert votes[0]["by_type"] == {"sf8.call": 1.0, "sf8.ballot": 2.0, "sf8.result": 1.0}
    assert data["inform"]["focused"]["bytes"] > 0 and data["inform"]["broadcast"]["bytes"] > 0
    assert data["footprint"]["one"]["rss_mb_per_agent"] > 0
    assert "1. Decision latency" in result.stdout
