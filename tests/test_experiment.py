"""The experiment runner: a short run writes the CSV and the PNG with the expected columns and rows."""

from __future__ import annotations

import csv
from pathlib import Path

import pytest
from typer.testing import CliRunner

from bite.team.experiment import COLUMNS, RunRow, experiment_figure, runs_label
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


def _rows(runs: dict[str, int]) -> list[RunRow]:
    out = []
    for config, n in runs.items():
        for k in range(n):
            t = 10.0 + k + len(config)
            out.append(RunRow(config, k + 1, k, t, 0.3, 0.1, 0.2, 0.05, 40, 4000, 50.0, True))
    return out


def test_the_plot_shows_configurations_as_categories_with_error_bars() -> None:
    """No line joins one configuration to the next: every series is markers with error bars."""
    pytest.importorskip("matplotlib")
    import matplotlib.pyplot as plt
    from matplotlib.collections import LineCollection

    fig = experiment_figure(_rows({"1": 3, "4": 3, "vote": 3}))
    try:
        lines = [ln for ax in fig.axes for ln in ax.get_lines()]
        joined = [ln.get_label() for ln in lines if len(ln.get_xdata()) > 1 and ln.get_linestyle() not in ("None", "")]
        assert joined == []
        bars = [c for ax in fig.axes for c in ax.collections if isinstance(c, LineCollection)]
        assert len(bars) == 4  # interaction, synchronization, allocation and task time
        assert [t.get_text() for t in fig.axes[0].get_xticklabels()] == ["1", "4", "vote"]
        assert "3 runs each" in fig.axes[0].get_title()
    finally:
        plt.close(fig)


def test_one_run_is_one_run() -> None:
    """Titles and progress say "1 run", not "1 runs"."""
    pytest.importorskip("matplotlib")
    import matplotlib.pyplot as plt

    assert (runs_label(1), runs_label(5)) == ("1 run", "5 runs")
    fig = experiment_figure(_rows({"1": 1, "4": 1}))
    try:
        title = fig.axes[0].get_title()
        assert "1 run each" in title and "1 runs" not in title
    finally:
        plt.close(fig)
