"""``bite-agent``: one robot's agent, joining its team through a Zenoh router.

The flags only fill an :class:`~bite.agent.config.AgentConfig` (or ``--config-json`` gives one whole,
as ``bite run --processes`` does); validation, assembly and the run are the library's.
"""

from __future__ import annotations

import json
import sys
from typing import Annotated, Any

import typer

from bite.agent.assembly import freeze_startup, open_agent
from bite.agent.config import AgentConfig, AgentReport, agent_config, write_report
from bite.bus.session import zenoh_config as bus_zenoh_config
from bite.errors import BiteError, ConfigError, SpecError
from bite.logs import configure_logging
from bite.robots import driver_names
from bite.spec import load_team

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

# each driver's own flags: parameter name -> the option it sets (None: parsed by _driver_flags)
DRIVER_FLAGS: dict[str, dict[str, str | None]] = {
    "aibo": {
        "aibo_host": "host",
        "aibo_model": "model",
        "aibo_flavor": "flavor",
        "port_offset": "port_offset",
        "perception": "perception",
    },
    "player": {"player": None},
    "ros2": {"ros_namespace": "namespace", "ros_domain": "domain", "ros_peers": "peers"},
}

# what a config path means as a flag, for error messages (the driver's own, by driver)
DRIVER_PATHS = {
    kind: {f"$.driver.{opt}": f"--{flag.replace('_', '-')}" for flag, opt in flags.items() if opt}
    for kind, flags in DRIVER_FLAGS.items()
}
DRIVER_PATHS["player"] = {f"$.driver.{o}": "--player" for o in ("host", "port", "index")}

FLAGS = {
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


def flag_error(message: str, kind: str | None = None) -> str:
    """A config error, with the field's path named as the flag that sets it (``kind``'s own
    flags for the driver's options)."""
    flags = {**FLAGS, **DRIVER_PATHS.get(kind or "", {})}
    for path, flag in sorted(flags.items(), key=lambda kv: -len(kv[0])):
        if f"`{path}`" in message:
            return message.replace(f"`{path}`", f"{flag} ({path})")
    return message


def _player_address(value: str) -> dict[str, Any]:
    """``HOST:PORT[:INDEX]`` as the Player driver's host, port and index."""
    host, _, rest = value.partition(":")
    port, _, index = rest.partition(":")
    try:
        out: dict[str, Any] = {"host": host or "127.0.0.1", "port": int(port)}
        if index:
            out["index"] = int(index)
    except ValueError:
        raise ConfigError(f"--player wants HOST:PORT[:INDEX] (e.g. localhost:6665), not {value!r}") from None
    return out


def _driver_option(item: str) -> tuple[str, Any]:
    """``KEY=VALUE``, the value read as a JSON scalar when it is one (a number, true), else text."""
    key, eq, raw = item.partition("=")
    if not eq or not key:
        raise ConfigError(f"--driver-option wants KEY=VALUE, not {item!r}")
    try:
        value = json.loads(raw)
    except ValueError:
        value = raw
    return key, value if isinstance(value, str | int | float | bool) or value is None else raw


def _spec_driver(spec: str, robot: str, configuration: str | None) -> str:
    """The driver the spec names for ``robot``, else kinematic (SpecError for a bad spec)."""
    team = load_team(spec, configuration)
    if robot not in team.robots:
        return "kinematic"  # the config's check names the missing robot
    named = team.driver_for(robot)
    return named.kind if named is not None else "kinematic"


def driver_choice(
    ctx: typer.Context,
    driver: str | None,
    values: dict[str, Any],
    extra: list[str],
    spec: str,
    robot: str,
    configuration: str | None,
) -> dict[str, Any] | None:
    """The driver field of the config from the flags: None when neither ``--driver`` nor any
    driver's flag was given (the spec decides); a driver's flags under another driver are refused."""
    given = {name: kind for kind, flags in DRIVER_FLAGS.items() for name in flags if _given(ctx, name)}
    if driver is None and not given and not extra:
        return None
    effective = driver or _spec_driver(spec, robot, configuration)
    wrong = {name: kind for name, kind in given.items() if kind != effective}
    if wrong:
        names = [f"--{n.replace('_', '-')}" for n in wrong]
        owners = sorted(set(wrong.values()))
        verb = "applies" if len(names) == 1 else "apply"
        raise ConfigError(
            f"{', '.join(names)} {verb} only with --driver {' or '.join(owners)} (the driver is {effective})"
        )
    options: dict[str, Any] = {}
    for name, kind in given.items():
        option = DRIVER_FLAGS[kind][name]
        if option is None:
            options.update(_player_address(str(values[name])))
        else:
            options[option] = values[name]
    options.update(_driver_option(item) for item in extra)
    return {"kind": effective, "options": options}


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
        str | None,
        Opt(
            "--driver",
            help=f"The robot's driver: {', '.join(driver_names())} (default: the one the spec names for this"
            " robot, else kinematic, simulated here). `bite drivers` lists them.",
        ),
    ] = None,
    driver_option: Annotated[
        list[str] | None,
        Opt("--driver-option", help="KEY=VALUE: one option of the driver (repeatable), for any driver."),
    ] = None,
    aibo_host: Annotated[str, Opt("--aibo-host", help="The AIBO's address (with --driver aibo).")] = "127.0.1.1",
    aibo_model: Annotated[str, Opt("--aibo-model", help="ERS-7, ERS-210 or ERS-220; must match the robot.")] = "ERS-7",
    aibo_flavor: Annotated[
        str | None, Opt("--aibo-flavor", help="Tekkotsu 2.4, 4.x or 5.x (default: detected from the robot's menu).")
    ] = None,
    port_offset: Annotated[int, Opt("--port-offset", help="Add this to every Tekkotsu port.")] = 0,
    perception: Annotated[
        str, Opt("--perception", help="camera (the robot's SegCam), truth (the simulator's feed) or none.")
    ] = "camera",
    player: Annotated[
        str | None, Opt("--player", help="HOST:PORT[:INDEX] of the robot's Player server (with --driver player).")
    ] = None,
    ros_namespace: Annotated[
        str | None, Opt("--ros-namespace", help="The ROS 2 base's namespace (with --driver ros2; default /ROBOT).")
    ] = None,
    ros_domain: Annotated[
        int | None, Opt("--ros-domain", help="The ROS 2 domain id (with --driver ros2; default ROS_DOMAIN_ID or 0).")
    ] = None,
    ros_peers: Annotated[
        str | None, Opt("--ros-peers", help="odom (teammates from their odometry topics) or none (with --driver ros2).")
    ] = None,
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
    kind = driver
    try:
        if config_json is not None:
            cfg = AgentConfig.from_json(config_json)
        else:
            if spec is None or robot is None:
                raise ConfigError("--spec and --robot are required (or --config-json)")
            values = {
                "aibo_host": aibo_host,
                "aibo_model": aibo_model,
                "aibo_flavor": aibo_flavor,
                "port_offset": port_offset,
                "perception": perception,
                "player": player,
                "ros_namespace": ros_namespace,
                "ros_domain": ros_domain,
                "ros_peers": ros_peers,
            }
            drive = driver_choice(ctx, driver, values, list(driver_option or ()), spec, robot, config)
            kind = drive["kind"] if drive else None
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
        print(f"error: {flag_error(str(exc), kind)}", file=sys.stderr)
        raise typer.Exit(EXIT_BAD_INPUT) from None
    except SpecError as exc:
        print_spec_error(spec or "", exc)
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
