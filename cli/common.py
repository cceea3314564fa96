"""What both commands share: loading a spec with a clear refusal, exit codes."""

from __future__ import annotations

import sys

import typer

from bite.errors import SpecError
from bite.spec import Team, load_team

EXIT_OK = 0
EXIT_FAILED = 1
EXIT_BAD_INPUT = 2
EXIT_INTERRUPTED = 130


def team_or_exit(spec: str, config: str | None) -> Team:
    """Load and check ``spec``; on problems print them all and exit 2."""
    try:
        return load_team(spec, config)
    except SpecError as exc:
        n = len(exc.problems)
        print(f"{spec}: {n} problem{'s' if n != 1 else ''}:", file=sys.stderr)
        for p in exc.problems:
            print(f"  {p.path or '(file)'}: {p.message}", file=sys.stderr)
        raise typer.Exit(EXIT_BAD_INPUT) from None
