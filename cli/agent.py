"""``bite-agent``: one robot's agent, joining its team through a Zenoh router."""

from __future__ import annotations

import asyncio
import json
import sys
from pathlib import Path
from typing import Annotated

import msgspec
import typer

from bite.agent import Agent, AgentReport, start_pose
from bite.bus import Bus, BusConfig
from bite.errors import BiteError
from bite.logs import configure_logging
from bite.robots import KinematicWorld

from .common import EXIT_BAD_INPUT, EXIT_FAILED, EXIT_INTERRUPTED, team_or_exit

app = typer.Typer(add_completion=False, pretty_exceptions_enable=False)


@app.command(help="Run one robot's agent: the kernel and world model of ROBOT, on the team's Zenoh network.")
def agent(
    spec: Annotated[str, typer.Option("--spec", help="The team spec (YAML).")],
    robot: Annotated[str, typer.Option("--robot", help="Which robot of the spec this agent runs.")],
    connect: Annotated[
        list[str], typer.Option("--connect", help="Router endpoint, e.g. tcp/127.0.0.1:7447 (repeatable).")
    ] = ["tcp/127.0.0.1:7447"],  # noqa: B006
    config: Annotated[str | None, typer.Option("--config", "-c", help="A named configuration of the spec.")] = None,
    mode: Annotated[str, typer.Option("--mode", help="Zenoh mode: client (to a router) or peer.")] = "client",
    speed: Annotated[
        float, typer.Option("--speed", min=0.1, max=100.0, help="Simulated time scale of the kinematic robot.")
    ] = 1.0,
    lease_ms: Annotated[
        int, typer.Option("--lease-ms", min=200, help="Liveliness lease: a frozen teammate is noticed after this.")
    ] = 2000,
    report: Annotated[
        str | None, typer.Option("--report", help="Write this agent's final report as JSON here.")
    ] = None,
    log_level: Annotated[str, typer.Option("--log-level", help="debug, info, warning or error.")] = "info",
) -> None:
    """Exit 0 when the mission is done, 1 when it failed, 2 for bad input, 130 on Ctrl-C."""
    configure_logging(log_level)
    team = team_or_exit(spec, config)
    if robot not in team.robots:
        print(f"error: robot {robot!r} is not in {spec} (robots: {', '.join(team.robots)})", file=sys.stderr)
        raise typer.Exit(EXIT_BAD_INPUT)
    try:
        bus_config = BusConfig(mode=mode, connect=tuple(connect), lease_ms=lease_ms)
    except BiteError as exc:
        print(f"error: {exc}", file=sys.stderr)
        raise typer.Exit(EXIT_BAD_INPUT) from None

    async def main() -> AgentReport:
        world = KinematicWorld(speed=speed)
        for other in team.robots:
            world.place(other, *start_pose(team, other))
        driver = world.add(robot, *start_pose(team, robot))
        bus = Bus(team.spec.mission, robot, bus_config)
        async with asyncio.TaskGroup() as tg:
            ticker = tg.create_task(world.run())
            try:
                return await Agent(team, robot, bus, driver, world=world).run()
            finally:
                ticker.cancel()

    try:
        result = asyncio.run(main())
    except KeyboardInterrupt:
        result = AgentReport(robot, "stopped", "stopped by the user")
        _write(report, result)
        raise typer.Exit(EXIT_INTERRUPTED) from None
    _write(report, result)
    if result.status != "done":
        print(f"robot {robot}: {result.status}: {result.error}", file=sys.stderr)
        raise typer.Exit(EXIT_FAILED)


def _write(path: str | None, result: AgentReport) -> None:
    if path:
        data = {
            "robot": result.robot,
            "status": result.status,
            "error": result.error,
            "stats": msgspec.to_builtins(result.stats),
        }
        Path(path).write_text(json.dumps(data))


def main() -> None:
    """Entry point of ``bite-agent``."""
    app()


if __name__ == "__main__":
    main()
