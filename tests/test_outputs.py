"""Outputs are checked before the work starts; a stopped experiment keeps the runs it finished."""

from __future__ import annotations

import csv
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from bite.team.outputs import file_problem, folder_problem

from conftest import FORMATION


def bite(*args: str, timeout: float = 60) -> subprocess.CompletedProcess[str]:
    """Run ``bite`` as a real process; bounded in time."""
    return subprocess.run(
        [sys.executable, "-m", "bite_cli.main", *args], capture_output=True, text=True, timeout=timeout
    )


def test_a_file_that_cannot_be_created_is_found_by_trying_not_by_mode_bits(tmp_path: Path) -> None:
    """/proc accepts no new file even for root (whose mode bits say writable); a missing folder,
    a folder given as a file and a file under a file are refused; a fine path is left as it was."""
    plain = tmp_path / "plain"
    plain.write_text("keep")
    assert "cannot be written" in (file_problem("/proc/bite-x.json", "--json") or "")
    assert "does not exist" in (file_problem(str(tmp_path / "no" / "x.json"), "--json") or "")
    assert "is a folder" in (file_problem(str(tmp_path), "--plot") or "")
    assert file_problem(str(plain / "x.png"), "--plot") is not None
    assert file_problem(str(plain), "--json") is None and plain.read_text() == "keep"
    assert file_problem(str(tmp_path / "new.json"), "--json") is None and not (tmp_path / "new.json").exists()
    assert "is a file" in (folder_problem(str(plain), "--out") or "")
    assert "cannot be written" in (folder_problem(str(plain / "exp"), "--out") or "")
    assert folder_problem(str(tmp_path / "a" / "b"), "--out") is None and (tmp_path / "a" / "b").is_dir()


@pytest.mark.parametrize(
    "words",
    [
        ["experiment", str(FORMATION), "--out", "{file}/exp"],
        ["chaos", str(FORMATION), "--out", "{file}/exp"],
        ["chaos", str(FORMATION), "--out", "/proc/bite-chaos"],
        ["run", str(FORMATION), "--plot", "/proc/bite-x.png"],
        ["run", str(FORMATION), "--json", "/proc/bite-x.json"],
    ],
)
def test_an_output_that_cannot_be_written_is_one_line_and_exit_2_before_any_work(
    words: list[str], tmp_path: Path
) -> None:
    """bite experiment/chaos --out under a file or in /proc, bite run --plot/--json in /proc: one
    error line naming the option, exit 2, no traceback, and nothing was run."""
    plain = tmp_path / "plain"
    plain.write_text("")
    r = bite(*(w.replace("{file}", str(plain)) for w in words))
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: --") and "Traceback" not in r.stderr, r.stderr
    assert r.stdout == ""  # no mission, no chaos banner, no progress


@pytest.mark.slow
def test_ctrl_c_during_an_experiment_keeps_the_runs_already_finished(tmp_path: Path) -> None:
    """SIGINT after the first of two runs: exit 130, and experiment.csv holds that finished run
    (it was written as it finished), the stop message says so."""
    cmd = [sys.executable, "-m", "bite_cli.main", "experiment", str(FORMATION), "--configs", "1", "--runs", "2"]
    cmd += ["--speed", "20", "--out", str(tmp_path)]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert proc.stdout is not None
        for _ in range(200):  # bounded: one line per finished run, a few lines of progress
            line = proc.stdout.readline()
            if not line or line.startswith("run 1/2 done"):
                break
        assert line.startswith("run 1/2 done"), line
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            os.kill(proc.pid, signal.SIGKILL)
            proc.wait()
    assert proc.returncode == 130, err
    rows = list(csv.DictReader((tmp_path / "experiment.csv").read_text().splitlines()))
    assert [(r["configuration"], r["run"]) for r in rows] == [("1", "1")]
    assert f"the 1 finished run(s) are in {tmp_path / 'experiment.csv'}" in err
