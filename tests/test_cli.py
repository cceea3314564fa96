"""The command lines' own options: --version and -h on both entry points."""

from __future__ import annotations

import subprocess
import sys

import pytest
from typer.testing import CliRunner

from bite import __version__
from bite_cli.agent import app as agent_app
from bite_cli.main import app

COMMANDS = [(app, []), (app, ["run"]), (app, ["deploy", "check"]), (agent_app, [])]


@pytest.mark.parametrize(("cli", "words"), COMMANDS, ids=["bite", "bite run", "bite deploy check", "bite-agent"])
def test_short_h_is_help(cli: object, words: list[str]) -> None:
    """-h prints the same help as --help and exits 0, on the tool and on its subcommands."""
    runner = CliRunner()
    short = runner.invoke(cli, [*words, "-h"])  # type: ignore[arg-type]
    long = runner.invoke(cli, [*words, "--help"])  # type: ignore[arg-type]
    assert short.exit_code == 0 and "Usage:" in short.output, short.output
    assert short.output == long.output


@pytest.mark.parametrize("module", ["bite_cli.main", "bite_cli.agent"])
def test_version_prints_the_version_and_exits_0(module: str) -> None:
    """`bite --version` and `bite-agent --version` print the package version (no spec or robot needed)."""
    done = subprocess.run([sys.executable, "-m", module, "--version"], capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == f"bite {__version__}"


def test_bite_without_arguments_still_shows_help() -> None:
    """The version callback does not change `bite` alone: it lists the commands."""
    result = CliRunner().invoke(app, [])
    assert "inspect" in result.output and "run" in result.output
