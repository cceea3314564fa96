"""``bite``: check a team spec, print its schema, run a whole team locally, run a router."""

from __future__ import annotations

import asyncio
import json
import signal
import sys
import threading
from typing import Annotated

import typer

from bite.bus import Router
from bite.display import TeamDisplay, summary
from bite.errors import BiteError
from bite.logs import configure_logging
from bite.spec import json_schema
from bite.team import run_team

from .common import EXIT_BAD_INPUT, EXIT_FAILED, EXIT_INTERRUPTED, team_or_exit

app = typer.Typer(
    help="bite: a robot team runs a team task written as data, while bite does the coordination.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)

SpecArg = Annotated[str, typer.Argument(help="The team spec (YAML), e.g. examples/formation/formation.yaml.")]
ConfigOpt = Annotated[
    str | None, typer.Option("--config", "-c", help="A named configuration of the spec (rebinds labelled points).")
]


@app.command()
def check(spec: SpecArg, config: ConfigOpt = None) -> None:
    """Validate a team spec: list every problem (exit 2), or summarize it (exit 0)."""
    team = team_or_exit(spec, config)
    s = team.spec
    g = team.graph
    atomic = sum(1 for b in g.behaviors.values() if b.atomic)
    print(f"{spec}: ok")
    print(f"  mission     {s.mission}")
    print(f"  robots      {', '.join(team.robots)}")
    subteams = ", ".join(f"{k} {{{', '.join(v)}}}" for k, v in s.subteams.items()) or "(whole team and singletons)"
    print(f"  subteams    {subteams}")
    composite = len(g.behaviors) - atomic
    print(f"  behaviors   {len(g.behaviors)} ({atomic} atomic, {composite} with children), start: {g.start}")
    print(f"  facts       {', '.join(s.facts) or '-'}")
    print(f"  configuration {team.configuration or '(as written)'}; available: {', '.join(s.configurations) or '-'}")
    print("  points")
    for b, p in g.points():
        label = f" [{p.label}]" if p.label else ""
        print(f"    {b.name:<14} {p.kind:<9} {p.protocol}{label}")


@app.command()
def schema() -> None:
    """Print the JSON Schema of spec files (for editors)."""
    print(json.dumps(json_schema(), indent=2))


@app.command()
def run(
    spec: SpecArg,
    config: ConfigOpt = None,
    processes: Annotated[bool, typer.Option("--processes", help="Run each agent in its own OS process.")] = False,
    speed: Annotated[
        float,
        typer.Option("--speed", min=0.1, max=100.0, help="Simulated time runs this many times faster than real time."),
    ] = 1.0,
    listen: Annotated[
        list[str] | None, typer.Option("--listen", help="Router endpoint (default: a free loopback port).")
    ] = None,
    log_level: Annotated[
        str, typer.Option("--log-level", help="debug, info, warning or error (logs go to stderr).")
    ] = "warning",
    json_out: Annotated[str | None, typer.Option("--json", help="Also write the summary as JSON to this file.")] = None,
) -> None:
    """Run the whole team on this machine: an embedded Zenoh router and one agent per robot.

    Shows live which behavior each robot executes and which interaction runs, then a summary.
    Exit 0 when every robot finished, 1 when one failed, 2 for a bad spec, 130 on Ctrl-C.
    """
    configure_logging(log_level)
    team = team_or_exit(spec, config)
    display = TeamDisplay(team.robots)
    try:
        with display:
            report = asyncio.run(
                run_team(
                    team,
                    processes=processes,
                    speed=speed,
                    on_state=display.update,
                    listen=tuple(listen or ()),
                    agent_log_level=log_level,
                )
            )
    except KeyboardInterrupt:
        print("\nstopped: every robot was stopped and every session closed", file=sys.stderr)
        raise typer.Exit(EXIT_INTERRUPTED) from None
    except BiteError as exc:
        print(f"error: {exc}", file=sys.stderr)
        raise typer.Exit(EXIT_FAILED) from None
    print()
    print(summary(report))
    if json_out:
        with open(json_out, "w") as f:
            json.dump(_report_json(report), f, indent=2)
    raise typer.Exit(0 if report.ok else EXIT_FAILED)


def _report_json(report) -> dict[str, object]:  # type: ignore[no-untyped-def]
    import msgspec

    return {
        "configuration": report.configuration,
        "ok": report.ok,
        "task_s": report.robot_task_s,
        "task_wall_s": report.task_s,
        "speed": report.speed,
        "wall_s": report.wall_s,
        "robots": [
            {"robot": r.robot, "status": r.status, "error": r.error, "stats": msgspec.to_builtins(r.stats)}
            for r in report.reports
        ],
    }


@app.command()
def router(
    listen: Annotated[
        list[str] | None, typer.Option("--listen", help="Endpoint to listen on, e.g. tcp/127.0.0.1:7447 (repeatable).")
    ] = None,
    config_file: Annotated[str | None, typer.Option("--config", help="A zenoh router config file (json5).")] = None,
) -> None:
    """Run a Zenoh router that agents join with ``bite-agent --connect``. Ctrl-C stops it."""
    endpoints = tuple(listen or ()) or (() if config_file else ("tcp/127.0.0.1:7447",))
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    try:
        with Router(endpoints, config_file) as r:
            print(f"router listening on {', '.join(r.endpoints) or '(from config)'}; Ctrl-C stops it", flush=True)
            while not stop.wait(0.5):
                pass
    except KeyboardInterrupt:
        raise typer.Exit(EXIT_INTERRUPTED) from None
    except BiteError as exc:
        print(f"error: {exc}", file=sys.stderr)
        raise typer.Exit(EXIT_BAD_INPUT) from None


def main() -> None:
    """Entry point of ``bite``."""
    app()


if __name__ == "__main__":
    main()
