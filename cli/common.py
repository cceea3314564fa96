"""What both commands share: loading a spec with a clear refusal, the log-level option, exit codes,
--version and -h."""

from __future__ import annotations

import asyncio
import inspect
import signal
import sys
from collections.abc import Coroutine
from typing import Annotated, Any, TypeVar

import typer

from bite.errors import SpecError
from bite.spec import Team, load_team

EXIT_OK = 0
EXIT_FAILED = 1
EXIT_BAD_INPUT = 2
EXIT_INTERRUPTED = 130
EXIT_TERMINATED = 143

T = TypeVar("T")

HELP_OPTIONS = {"help_option_names": ["-h", "--help"]}


def _print_version(value: bool) -> None:
    if value:
        from bite import __version__

        print(f"bite {__version__}")
        raise typer.Exit(0)


VersionOpt = Annotated[
    bool,
    typer.Option("--version", callback=_print_version, is_eager=True, help="Print the version and exit."),
]


LOG_LEVELS = ("debug", "info", "warning", "error")


def _log_level(value: str) -> str:
    if value.lower() not in LOG_LEVELS:
        raise typer.BadParameter(f"{value!r} is not a log level; use one of {', '.join(LOG_LEVELS)}")
    return value.lower()


LogLevelOpt = Annotated[
    str, typer.Option("--log-level", callback=_log_level, help="debug, info, warning or error (logs go to stderr).")
]
"""The ``--log-level`` option of every command that logs: an unknown level is bad input (exit 2)."""


class Terminated(Exception):
    """SIGTERM arrived; everything was stopped in order."""


def run_async(main: Coroutine[Any, Any, T]) -> T:
    """``asyncio.run(main)`` where SIGTERM, like Ctrl-C, cancels ``main`` so it shuts down in order.

    Raises KeyboardInterrupt after Ctrl-C and :class:`Terminated` after SIGTERM.
    """
    terminated = False

    async def wrapper() -> T:
        nonlocal terminated
        task = asyncio.current_task()
        assert task is not None

        def on_term() -> None:
            nonlocal terminated
            terminated = True
            task.cancel()

        asyncio.get_running_loop().add_signal_handler(signal.SIGTERM, on_term)
        return await main

    try:
        return asyncio.run(wrapper())
    except asyncio.CancelledError:
        if terminated:
            raise Terminated from None
        raise


def print_spec_error(spec: str, exc: SpecError) -> None:
    """Print every problem of a refused spec, with its path inside the file."""
    n = len(exc.problems)
    print(f"{spec}: {n} problem{'s' if n != 1 else ''}:", file=sys.stderr)
    for p in exc.problems:
        print(f"  {p.path or '(file)'}: {p.message}", file=sys.stderr)


def team_or_exit(spec: str, config: str | None) -> Team:
    """Load and check ``spec`` (a file, or a shipped example's bare name: ``formation``); on
    problems print them all and exit 2."""
    from bite.spec.shipped import resolve_spec

    spec = resolve_spec(spec)
    try:
        return load_team(spec, config)
    except SpecError as exc:
        print_spec_error(spec, exc)
        raise typer.Exit(EXIT_BAD_INPUT) from None


def unwrap_help(app: typer.Typer) -> None:
    """Give each command of ``app`` (and of its groups) its docstring as help with the lines of
    each paragraph joined: Typer's help keeps a docstring's line breaks, so text wrapped for the
    source came out wrapped twice, ragged. A paragraph of list items keeps its lines."""
    for info in app.registered_commands:
        if info.help is None and info.callback is not None and info.callback.__doc__:
            info.help = _unwrapped(info.callback.__doc__)
    for group in app.registered_groups:
        if group.typer_instance is not None:
            unwrap_help(group.typer_instance)


def _unwrapped(doc: str) -> str:
    out = []
    for paragraph in inspect.cleandoc(doc).split("\n\n"):
        lines = paragraph.splitlines()
        if any(line.lstrip().startswith(("- ", "* ")) for line in lines):
            out.append(paragraph)
        else:
            out.append(" ".join(line.strip() for line in lines))
    return "\n\n".join(out)
