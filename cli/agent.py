"""``bite-agent``: one robot's agent, joining its team through a Zenoh router.

The flags only fill an :class:`~bite.config.AgentConfig` (or ``--config-json`` gives one whole,
as ``bite run --processes`` does); validation, assembly and the run are the library's.
"""

from __future__ import annotations

import sys
from typing import Annotated, Any

import typer

from bite.assembly import freeze_startup, open_agent
from bite.bus.session import zenoh_config as bus_zenoh_config
from bite.config import AgentConfig, AgentReport, agent_config, write_report
from bite.errors import BiteError, ConfigError, SpecError
from bite.logs import configure_logging

from .common import (
    EXIT_BAD_INPUT,
    EXIT_FAILED,
    EXIT_INTERRUPTED,
    EXIT_TERMINATED,
    HELP_OPTIONS,
    LogLevelOpt,
    Terminated,
    VersionOpt,
    print_spec_error,
    run_async,
    unwrap_help,
)

app = typer.Typer(add_completion=False, pretty_exceptions_enable=False, context_settings=HELP_OPTIONS)

Opt = typer.Option

# what a config path means as a flag, for error messages
FLAGS = {
    "$.driver.model": "--aibo-model",
    "$.driver.flavor": "--aibo-flavor",
    "$.driver.perception": "--perception",
    "$.driver.port_offset": "--port-offset",
    "$.driver.kind": "--driver",
    "$.driver": "--driver",
    "$.bus.mode": "--mode",
    "$.bus.lease_ms": "--lease-ms",
    "$.speed": "--speed",
    "$.inform": "--inform",
    "$.state_rate": "--state-rate",
    "$.log_level": "--log-level",
}


def _given(ctx: typer.Context, name: str) -> bool:
    """Whether the option ``name`` was given on the command line (not left at its default)."""
    source = ctx.get_parameter_source(name)
    return source is not None and source.name != "DEFAULT"


def flag_error(message: str) -> str:
    """A config error, with the field's path named as the flag that sets it."""
    for path, flag in sorted(FLAGS.items(), key=lambda kv: -len(kv[0])):
        if f"`{path}`" in message:
            return message.replace(f"`{path}`", f"{flag} ({path})")
    return message


@app.command(
    help="Run one robot's agent: the kernel and world model of ROBOT, on the team's Zenoh network."
    " Exit 0 when the mission is done, 1 when it failed, 2 for bad input, 130 on Ctrl-C, 143 on SIGTERM."
)
def agent(
    ctx: typer.Context,
    spec: Annotated[str | None, Opt("--spec", help="The team spec (YAML).")] = None,
    robot: Annotated[str | None, Opt("--robot", help="Which robot of the spec this agent runs.")] = None,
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
        str | None, Opt("--aibo-flavor", help="Tekkotsu 2.4, 4.x or 5.x (default: detected from the robot's menu).")
    ] = None,
    port_offset: Annotated[int, Opt("--port-offset", help="Add this to every Tekkotsu port.")] = 0,
    perception: Annotated[
        str, Opt("--perception", help="camera (the robot's SegCam), truth (the simulator's feed) or none.")
    ] = "camera",
    speed: Annotated[float, Opt("--speed", help="Robot time runs this many times faster (0.1 to 100).")] = 1.0,
    lease_ms: Annotated[int, Opt("--lease-ms", help="A frozen teammate is noticed after this (>= 200).")] = 2000,
    state_rate: Annotated[float, Opt("--state-rate", help="State messages per second while moving.")] = 20.0,
    inform: Annotated[
        str, Opt("--inform", help="focused (Algorithms 2 and 3) or broadcast (the baseline).")
    ] = "focused",
    report: Annotated[str | None, Opt("--report", help="Write this agent's final report as JSON here.")] = None,
    record: Annotated[
        str | None, Opt("--record", help="Record what this agent sees of the mission into this MCAP file.")
    ] = None,
    log_level: LogLevelOpt = "info",
    config_json: Annotated[
        str | None, Opt("--config-json", help="The whole agent configuration as JSON (instead of the flags).")
    ] = None,
    version: VersionOpt = False,
) -> None:
    """Exit 0 when the mission is done, 1 when it failed, 2 for bad input, 130 on Ctrl-C."""
    try:
        if config_json is not None:
            cfg = AgentConfig.from_json(config_json)
        else:
            if spec is None or robot is None:
                raise ConfigError("--spec and --robot are required (or --config-json)")
            drive: dict[str, Any] = {"kind": driver}
            aibo_only = ("aibo_host", "aibo_model", "aibo_flavor", "port_offset", "perception")
            given = [f"--{n.replace('_', '-')}" for n in aibo_only if _given(ctx, n)]
            if driver != "aibo" and given:
                verb = "applies" if len(given) == 1 else "apply"
                raise ConfigError(f"{', '.join(given)} {verb} only with --driver aibo (the driver is {driver})")
            if driver == "aibo":
                drive.update(
                    host=aibo_host, model=aibo_model, flavor=aibo_flavor, port_offset=port_offset, perception=perception
                )
            cfg = agent_config(
                spec=spec,
                robot=robot,
                configuration=config,
                bus={
                    "mode": mode,
                    "connect": list(connect or ()),
                    "lease_ms": lease_ms,
                    "zenoh_config": zenoh_config,
                    "tls_ca": tls_ca,
                    "tls_cert": tls_cert,
                    "tls_key": tls_key,
                },
                driver=drive,
                speed=speed,
                inform=inform,
                state_rate=state_rate,
                health_file=health_file,
                record=record,
                log_level=log_level,
            )
        bus_zenoh_config(cfg.bus.bus_config())  # a bad config or a missing certificate is named now
    except ConfigError as exc:
        print(f"error: {flag_error(str(exc))}", file=sys.stderr)
        raise typer.Exit(EXIT_BAD_INPUT) from None
    except BiteError as exc:
        print(f"error: {exc}", file=sys.stderr)
        raise typer.Exit(EXIT_BAD_INPUT) from None
    configure_logging(cfg.log_level)

    async def main() -> AgentReport:
        async with open_agent(cfg) as a:
            freeze_startup()
            return await a.run()

    try:
        result = run_async(main())
    except SpecError as exc:
        print_spec_error(cfg.spec, exc)
        raise typer.Exit(EXIT_BAD_INPUT) from None
    except ConfigError as exc:  # a duplicate robot id, a recording that cannot be written
        if report:
            write_report(report, AgentReport(robot=cfg.robot, status="failed", error=str(exc), config=cfg))
        print(f"error: {exc}", file=sys.stderr)
        raise typer.Exit(EXIT_BAD_INPUT) from None
    except (KeyboardInterrupt, Terminated) as exc:
        if report:
            write_report(
                report, AgentReport(robot=cfg.robot, status="stopped", error="stopped by a signal", config=cfg)
            )
        raise typer.Exit(EXIT_TERMINATED if isinstance(exc, Terminated) else EXIT_INTERRUPTED) from None
    except BiteError as exc:
        print(f"robot {cfg.robot}: error: {exc}", file=sys.stderr)
        raise typer.Exit(EXIT_FAILED) from None
    if report:
        write_report(report, result)
    if result.status != "done":
        print(f"robot {cfg.robot}: {result.status}: {result.error}", file=sys.stderr)
        if result.traceback and cfg.log_level == "debug":
            print(result.traceback, file=sys.stderr)
        raise typer.Exit(EXIT_FAILED)


unwrap_help(app)


def main() -> None:
    """Entry point of ``bite-agent``."""
    app()


if __name__ == "__main__":
    main()
