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
from bite.robots.aibo import FLAVORS, MODELS, PORTS, AiboDriver, marker_colors

from .common import EXIT_BAD_INPUT, EXIT_FAILED, EXIT_INTERRUPTED, EXIT_TERMINATED, Terminated, run_async, team_or_exit

app = typer.Typer(add_completion=False, pretty_exceptions_enable=False)

Opt = typer.Option


@app.command(help="Run one robot's agent: the kernel and world model of ROBOT, on the team's Zenoh network.")
def agent(
    spec: Annotated[str, Opt("--spec", help="The team spec (YAML).")],
    robot: Annotated[str, Opt("--robot", help="Which robot of the spec this agent runs.")],
    connect: Annotated[
        list[str] | None, Opt("--connect", help="Router endpoint (repeatable; default tcp/127.0.0.1:7447).")
    ] = None,
    zenoh_config: Annotated[
        str | None, Opt("--zenoh-config", help="A zenoh client config (json5), e.g. deployments/lab/agent-a.json5.")
    ] = None,
    tls_ca: Annotated[str | None, Opt("--tls-ca", help="CA certificate of a TLS router.")] = None,
    tls_cert: Annotated[str | None, Opt("--tls-cert", help="This robot's certificate (mutual TLS).")] = None,
    tls_key: Annotated[str | None, Opt("--tls-key", help="This robot's private key (mutual TLS).")] = None,
    health_file: Annotated[str | None, Opt("--health-file", help="Touch this file every second while healthy.")] = None,
    config: Annotated[str | None, Opt("--config", "-c", help="A named configuration of the spec.")] = None,
    mode: Annotated[str, Opt("--mode", help="Zenoh mode: client (to a router) or peer.")] = "client",
    driver: Annotated[
        str, Opt("--driver", help="kinematic (simulated here) or aibo (Tekkotsu over TCP).")
    ] = "kinematic",
    aibo_host: Annotated[str, Opt("--aibo-host", help="The AIBO's address (with --driver aibo).")] = "127.0.1.1",
    aibo_model: Annotated[str, Opt("--aibo-model", help="ERS-7, ERS-210 or ERS-220; must match the robot.")] = "ERS-7",
    aibo_flavor: Annotated[
        str | None, Opt("--aibo-flavor", help="Tekkotsu 2.4, 4.x or 5.x (default: 5.x, else 4.x).")
    ] = None,
    port_offset: Annotated[int, Opt("--port-offset", help="Add this to every Tekkotsu port.")] = 0,
    perception: Annotated[
        str, Opt("--perception", help="camera (the robot's SegCam), truth (the simulator's feed) or none.")
    ] = "camera",
    speed: Annotated[float, Opt("--speed", min=0.1, max=100.0, help="Robot time runs this many times faster.")] = 1.0,
    lease_ms: Annotated[int, Opt("--lease-ms", min=200, help="A frozen teammate is noticed after this.")] = 2000,
    report: Annotated[str | None, Opt("--report", help="Write this agent's final report as JSON here.")] = None,
    log_level: Annotated[str, Opt("--log-level", help="debug, info, warning or error.")] = "info",
) -> None:
    """Exit 0 when the mission is done, 1 when it failed, 2 for bad input, 130 on Ctrl-C."""
    configure_logging(log_level)
    team = team_or_exit(spec, config)
    problems = []
    if robot not in team.robots:
        problems.append(f"robot {robot!r} is not in {spec} (robots: {', '.join(team.robots)})")
    if driver not in ("kinematic", "aibo"):
        problems.append(f"--driver must be kinematic or aibo, not {driver!r}")
    if perception not in ("camera", "truth", "none"):
        problems.append(f"--perception must be camera, truth or none, not {perception!r}")
    if aibo_model not in MODELS:
        problems.append(f"--aibo-model must be one of {', '.join(MODELS)}, not {aibo_model!r}")
    if aibo_flavor is not None and aibo_flavor not in FLAVORS:
        problems.append(f"--aibo-flavor must be one of {', '.join(FLAVORS)}, not {aibo_flavor!r}")
    try:
        if (tls_cert is None) != (tls_key is None):
            raise BiteError("--tls-cert and --tls-key go together")
        if tls_cert and not tls_ca:
            raise BiteError("--tls-cert needs --tls-ca")
        endpoints = tuple(connect or ()) or (() if zenoh_config else ("tcp/127.0.0.1:7447",))
        extra = BusConfig.tls(tls_ca, tls_cert, tls_key) if tls_ca else {}
        bus_config = BusConfig(mode=mode, connect=endpoints, lease_ms=lease_ms, config_file=zenoh_config, extra=extra)
    except BiteError as exc:
        problems.append(str(exc))
    if problems:
        for p in problems:
            print(f"error: {p}", file=sys.stderr)
        raise typer.Exit(EXIT_BAD_INPUT)

    async def main() -> AgentReport:
        bus = Bus(team.spec.mission, robot, bus_config)
        pose = start_pose(team, robot)
        if driver == "aibo":
            aibo = AiboDriver(
                robot,
                aibo_host,
                model=aibo_model,
                flavor=aibo_flavor,
                ports=PORTS.shifted(port_offset),
                speed=speed,
                perception=perception,
                markers=marker_colors(team.robots, {r: a.get("color") for r, a in team.attributes().items()}),
                pose=pose,
            )
            return await Agent(team, robot, bus, aibo, health_file=health_file).run()
        world = KinematicWorld(speed=speed)
        for other in team.robots:
            world.place(other, *start_pose(team, other))
        kin = world.add(robot, *pose)
        async with asyncio.TaskGroup() as tg:
            ticker = tg.create_task(world.run())
            try:
                return await Agent(team, robot, bus, kin, world=world, health_file=health_file).run()
            finally:
                ticker.cancel()

    try:
        result = run_async(main())
    except (KeyboardInterrupt, Terminated) as exc:
        result = AgentReport(robot, "stopped", "stopped by a signal")
        _write(report, result)
        raise typer.Exit(EXIT_TERMINATED if isinstance(exc, Terminated) else EXIT_INTERRUPTED) from None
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
