"""One assembly: options reach agents the same way on every path; user-code failures are reported with their line."""

from __future__ import annotations

import asyncio
import io
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from bite.agent.config import AgentConfig, AgentReport, agent_config, read_report, write_report
from bite.errors import ConfigError
from bite.spec import load_team
from bite.team.display import TeamDisplay, summary
from bite.team.runner import TeamReport, agent_command, run_team, team_config

from conftest import FORMATION, ROOT

GUARD = 90.0  # hang guard for whole runs, not a performance bound


def test_a_config_round_trips_through_the_agent_command_line(tmp_path: Path) -> None:
    """The JSON handed to bite-agent --config-json decodes to the very config run_team built."""
    team = load_team(FORMATION, "vote")
    cfg = team_config(team, inform="broadcast", speed=5, driver={"kind": "aibo", "model": "ERS-210", "flavor": "4.x"})
    cmd = agent_command(cfg, tmp_path / "r.json")
    assert cmd[cmd.index("--config-json") + 1] == cfg.to_json().decode()
    again = AgentConfig.from_json(cmd[cmd.index("--config-json") + 1])
    assert again == cfg and again.configuration == "vote" and again.inform == "broadcast"


def test_bad_options_are_refused_with_the_field_path() -> None:
    """A wrong model or inform mode is refused once, by the config, naming its path."""
    with pytest.raises(ConfigError, match=r"\$\.driver\.model"):
        agent_config(spec="s.yaml", robot="a", driver={"kind": "aibo", "model": "ERS-9"})
    with pytest.raises(ConfigError, match=r"\$\.inform"):
        agent_config(spec="s.yaml", robot="a", inform="loud")
    with pytest.raises(ConfigError, match=r"\$\.speed"):
        agent_config(spec="s.yaml", robot="a", speed=0)
    cfg = agent_config(spec="s.yaml", robot="z", bus={"tls_cert": "a.pem"})
    problems = cfg.problems(["a", "b"])
    assert problems[0].startswith("robot 'z' is not in s.yaml") and any("tls_key" in p for p in problems)


def test_an_agent_process_ignores_a_bite_folder_where_the_team_was_started(tmp_path: Path) -> None:
    """A clone of bite beside the spec (a `bite/` folder in the working folder) does not stand in
    for the installed package in the agents `bite run --processes` starts."""
    shadow = tmp_path / "bite"
    shadow.mkdir()
    (shadow / "__init__.py").write_text("raise ImportError('the shadow bite/ was imported')\n")
    cmd = agent_command(agent_config(spec="s.yaml", robot="a"), tmp_path / "r.json")
    cmd = [*cmd[: cmd.index("--config-json")], "--help"]
    done = subprocess.run(cmd, cwd=tmp_path, capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    assert "shadow" not in done.stderr and "--config-json" in done.stdout


def test_reports_are_written_and_read_by_the_same_code(tmp_path: Path) -> None:
    """A report survives the file between bite-agent and run_team; a missing one names the exit code."""
    rep = AgentReport(robot="a", status="done", config=agent_config(spec="s.yaml", robot="a"))
    write_report(tmp_path / "a.json", rep)
    assert read_report(tmp_path / "a.json", "a", 0) == rep
    lost = read_report(tmp_path / "none.json", "b", -9)
    assert lost.status == "failed" and "code -9" in lost.error


async def _informs(processes: bool, inform: str) -> tuple[TeamReport, int]:
    team = load_team(FORMATION)
    cfg = team_config(team, driver={"kind": "kinematic"}, speed=20, inform=inform)
    async with asyncio.timeout(GUARD):
        report = await run_team(team, cfg, processes=processes)
    assert report.ok, [r.error for r in report.reports]
    return report, report.kinds().get("inform", 0)


@pytest.mark.slow
async def test_an_option_reaches_agents_alike_in_process_and_as_processes() -> None:
    """inform=broadcast (once lost on the --processes path) reaches every agent on both paths."""
    _, focused = await _informs(False, "focused")
    for processes in (False, True):
        report, broadcast = await _informs(processes, "broadcast")
        assert all(r.config is not None and r.config.inform == "broadcast" for r in report.reports)
        assert broadcast > focused  # the baseline sends every changed fact: the agents really ran it


async def test_a_kinematic_team_runs_shows_and_plots(tmp_path: Path) -> None:
    """The fast tier runs a whole team: live lines while it runs, a summary, and a PNG of the paths."""
    from bite.team.plot import plot_run

    team = load_team(FORMATION)
    out = io.StringIO()
    display = TeamDisplay(list(team.robots), out, live=False)
    with display:
        async with asyncio.timeout(GUARD):
            report = await run_team(
                team, team_config(team, driver={"kind": "kinematic"}, speed=20), on_state=display.update
            )
    assert report.ok and report.world is not None
    lines = out.getvalue()
    assert "triangle" in lines and "column" in lines and "S3" in lines
    text = summary(report)
    assert "result              completed" in text and "decisions           7 per robot" in text
    assert "distance covered" in text and "s3.done 6" in text
    png = tmp_path / "run.png"
    plot_run(report, team, str(png))
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


BROKEN = """\
mission: broken
robots: [{id: a}]
start: go
behaviors:
  go: {taskwork: "tasks:Turn"}
"""

TASKS = """\
from bite import Taskwork


class Turn(Taskwork):
    def __init__(self, ctx):
        super().__init__(ctx)
        self.gain = ctx.params["turn"]  # no such parameter: KeyError('turn')
"""


def test_a_taskwork_init_that_raises_is_a_taskwork_error_with_class_and_line(tmp_path: Path) -> None:
    """bite run exits 1 naming the behavior, the class, the exception and the file:line of the bug."""
    (tmp_path / "spec.yaml").write_text(BROKEN)
    (tmp_path / "tasks.py").write_text(textwrap.dedent(TASKS))
    cmd = [sys.executable, "-m", "bite_cli.main", "run", str(tmp_path / "spec.yaml"), "--driver", "kinematic"]
    result = subprocess.run(cmd, capture_output=True, text=True, timeout=GUARD, cwd=ROOT)
    assert result.returncode == 1, result.stdout + result.stderr
    out = result.stdout
    assert "behavior 'go' failed in __init__ of tasks:Turn: KeyError: 'turn'" in out
    assert "tasks.py:7 in __init__" in out
    debug = subprocess.run([*cmd, "--log-level", "debug"], capture_output=True, text=True, timeout=GUARD, cwd=ROOT)
    assert debug.returncode == 1
    assert "Traceback (most recent call last)" in debug.stdout and 'self.gain = ctx.params["turn"]' in debug.stdout


def test_bite_run_checks_its_outputs_before_the_run(tmp_path: Path) -> None:
    """Unwritable --json / --plot paths and a bad model are all refused at once, exit 2, before anything runs."""
    from typer.testing import CliRunner

    from bite_cli.main import app

    result = CliRunner().invoke(
        app,
        ["run", str(FORMATION), "--model", "ERS-9", "--json", str(tmp_path / "no" / "x.json"), "--plot", str(tmp_path)],
    )
    assert result.exit_code == 2
    err = result.output
    assert "--model must be one of" in err and "the folder" in err and "is a folder" in err
    assert "task time" not in err  # nothing ran
