"""The experiment runner: a short run writes the CSV and the PNG with the expected columns and rows."""

from __future__ import annotations

import csv
from pathlib import Path

import pytest
from typer.testing import CliRunner

from bite.experiment import COLUMNS
from bite_cli.main import app

from conftest import FORMATION

pytestmark = pytest.mark.slow


def test_short_experiment_writes_csv_png_and_table(tmp_path: Path) -> None:
    """Two configurations, one run each, at a high time scale: one CSV row per run, a PNG, a table."""
    pytest.importorskip("matplotlib")
    result = CliRunner().invoke(
        app, ["experiment", str(FORMATION), "--runs", "1", "--configs", "1,4", "--speed", "20", "--out", str(tmp_path)]
    )
    assert result.exit_code == 0, result.output
    with (tmp_path / "experiment.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert list(rows[0]) == COLUMNS
    assert [(r["configuration"], r["run"], r["success"]) for r in rows] == [("1", "1", "True"), ("4", "1", "True")]
    assert float(rows[0]["task_s"]) > 0 and int(rows[1]["messages"]) > int(rows[0]["messages"])  # SF5 talks
    assert (tmp_path / "experiment.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "task time" in result.output and "form. err" in result.output


def test_unknown_configuration_is_refused(tmp_path: Path) -> None:
    """Naming a configuration the spec lacks is a clear error, exit 2, before anything runs."""
    result = CliRunner().invoke(app, ["experiment", str(FORMATION), "--configs", "1,99", "--out", str(tmp_path)])
    assert result.exit_code == 2 and "99" in result.output
