"""``bite``: check a team spec, print its schema, run a whole team locally, run a router."""

from __future__ import annotations

import difflib
import json
import signal
import sys
import threading
import time
from collections.abc import Coroutine
from pathlib import Path
from typing import Annotated, Any

import typer

from bite.bus import Router, free_port
from bite.errors import BiteError, BusSetupError, ConfigError, MonitorError
from bite.logs import configure_logging
from bite.record.live import record_team
from bite.robots import DriverChoice, KinematicWorld, driver_names, plugin
from bite.robots.aibo import FLAVORS, MODELS, PORTS, FleetConfig, SimFleet
from bite.spec import Team, json_schema
from bite.team.display import TeamDisplay, describe_team, summary
from bite.team.outputs import file_problem, write_run_outputs, write_stopped_outputs
from bite.team.runner import TeamReport, run_team, team_config

from . import mesh as mesh_cli
from . import player as player_cli
from . import ros2 as ros2_cli
from .agent import flag_error
from .common import (
    EXIT_BAD_INPUT,
    EXIT_FAILED,
    EXIT_INTERRUPTED,
    EXIT_TERMINATED,
    HELP_OPTIONS,
    LogLevelOpt,
    Terminated,
    VersionOpt,
    run_async,
    team_or_exit,
    unwrap_help,
)

Opt = typer.Option

ABOUT = (
    "bite: a robot team runs a team task written as data, while bite does the coordination.\n\n"
    "To start: bite example formation my-team copies a shipped example (spec and taskwork) into"
    " my-team/; bite run formation runs it where it was installed."
)

app = typer.Typer(
    help=ABOUT,
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    context_settings=HELP_OPTIONS,
)


@app.callback()
def _bite(version: VersionOpt = False) -> None:
    """bite: a robot team runs a team task written as data, while bite does the coordination.

    To start: bite example formation my-team copies a shipped example (spec and taskwork) into
    my-team/; bite run formation runs it where it was installed.
    """


SpecArg = Annotated[
    str,
    typer.Argument(
        help="The team spec (YAML), e.g. examples/formation/formation.yaml, or a shipped example's name (formation)."
    ),
]
ConfigOpt = Annotated[
    str | None, typer.Option("--config", "-c", help="A named configuration of the spec (rebinds labelled points).")
]


@app.command()
def check(spec: SpecArg, config: ConfigOpt = None) -> None:
    """Validate a team spec: list every problem (exit 2), or summarize it (exit 0)."""
    team = team_or_exit(spec, config)
    print(f"{spec}: ok")
    print(describe_team(team))
    for w in team.warnings():
        print(f"warning: {w}", file=sys.stderr)


@app.command()
def graph(
    spec: SpecArg,
    config: ConfigOpt = None,
    out: Annotated[str, Opt("--out", "-o", help="The picture: FILE.svg, FILE.png or FILE.mmd (Mermaid text).")] = (
        "graph.svg"
    ),
) -> None:
    """Draw the behavior graph: nested behaviors, sequential edges, each point's protocol, the hierarchy."""
    from bite.graphview import FORMATS, GraphFormatError, write_graph

    team = team_or_exit(spec, config)
    try:
        path = write_graph(team, out)
    except GraphFormatError as exc:
        print(f"error: {exc}", file=sys.stderr)
        raise typer.Exit(EXIT_BAD_INPUT) from None
    except ImportError:
        print(f"error: a PNG needs matplotlib (pip install matplotlib); {', '.join(FORMATS)} work", file=sys.stderr)
        raise typer.Exit(EXIT_BAD_INPUT) from None
    except OSError as exc:
        print(f"error: cannot write {out}: {exc.strerror or exc}", file=sys.stderr)
        raise typer.Exit(EXIT_BAD_INPUT) from None
    print(f"wrote {path} (configuration {team.configuration or 'as written'})")


@app.command()
def monitor(
    connect: Annotated[
        list[str] | None, Opt("--connect", help="The team's router, e.g. tcp/127.0.0.1:7447 (repeatable).")
    ] = None,
    spec: Annotated[str | None, Opt("--spec", help="The team spec: names the mission and draws its graph.")] = None,
    config: ConfigOpt = None,
    mission: Annotated[str | None, Opt("--mission", help="The mission to watch (without --spec).")] = None,
    port: Annotated[int, Opt("--port", min=0, max=65535, help="The page's port (0: any free one).")] = 8765,
    host: Annotated[str, Opt("--host", help="The page's address (keep it local).")] = "127.0.0.1",
    zenoh_config: Annotated[
        str | None, Opt("--zenoh-config", help="A zenoh client config, e.g. the lab's operator.json5.")
    ] = None,
    log_level: Annotated[str, Opt("--log-level", help="debug, info, warning or error.")] = "warning",
) -> None:
    """Serve a live web page of a running team: graph with stacks, decisions, world, timeline.

    A read-only client of the team's router: it subscribes and never publishes. Ctrl-C stops it.
    """
    from bite.bus import BusConfig
    from bite.monitor import serve_monitor, tap_events

    configure_logging(log_level)
    team = team_or_exit(spec, config) if spec else None
    name = team.spec.mission if team else mission
    if not name:
        print("error: give --spec SPEC (graph and mission) or --mission NAME", file=sys.stderr)
        raise typer.Exit(EXIT_BAD_INPUT)
    if not connect and not zenoh_config:
        print("error: give --connect ENDPOINT (the team's router) or --zenoh-config FILE", file=sys.stderr)
        raise typer.Exit(EXIT_BAD_INPUT)
    bus = BusConfig(connect=tuple(connect or ()), config_file=zenoh_config)

    def ready(url: str) -> None:
        print(f"monitor of mission {name} on {url} (Ctrl-C stops it)", flush=True)

    _serve_page(serve_monitor(team, tap_events(name, bus), host, port, ready, mission=name))


def _serve_page(page: Coroutine[Any, Any, None]) -> None:
    """Run a monitor page until Ctrl-C; a page that cannot start is bad input (exit 2)."""
    try:
        run_async(page)
    except (KeyboardInterrupt, Terminated) as exc:
        raise typer.Exit(EXIT_TERMINATED if isinstance(exc, Terminated) else EXIT_INTERRUPTED) from None
    except MonitorError as exc:
        print(f"error: {exc}", file=sys.stderr)
        raise typer.Exit(EXIT_BAD_INPUT) from None
    except BiteError as exc:
        print(f"error: {exc}", file=sys.stderr)
        raise typer.Exit(EXIT_FAILED) from None


@app.command()
def replay(
    recording: Annotated[str, typer.Argument(help="A recording made with --record (MCAP).")],
    speed: Annotated[float, Opt("--speed", help="Replay this many times faster than recorded (0 < X).")] = 1.0,
    spec: Annotated[str | None, Opt("--spec", help="The team spec, to draw the graph.")] = None,
    config: ConfigOpt = None,
    port: Annotated[int, Opt("--port", min=0, max=65535, help="The page's port (0: any free one).")] = 8765,
    host: Annotated[str, Opt("--host", help="The page's address (keep it local).")] = "127.0.0.1",
) -> None:
    """Feed the monitor's web page from a recording, paced as recorded (Ctrl-C stops it)."""
    from bite.errors import RecordError
    from bite.monitor import serve_monitor
    from bite.record import Recording, replay_events

    configure_logging("warning")
    if not speed > 0:
        print(f"error: --speed must be above 0, not {speed:g}", file=sys.stderr)
        raise typer.Exit(EXIT_BAD_INPUT)
    team = team_or_exit(spec, config) if spec else None
    try:
        with Recording(recording) as r:
            mission = r.mission
    except RecordError as exc:
        print(f"error: {exc}", file=sys.stderr)
        raise typer.Exit(EXIT_BAD_INPUT) from None

    def ready(url: str) -> None:
        print(f"replay of {recording} (mission {mission}, x{speed:g}) on {url}; Ctrl-C stops it", flush=True)

    _serve_page(serve_monitor(team, replay_events(recording, speed), host, port, ready, mission=mission))


@app.command()
def example(
    name: Annotated[str | None, typer.Argument(help="The shipped example (leave out to list them).")] = None,
    folder: Annotated[str | None, typer.Argument(help="Where to copy it (default: a folder named after it).")] = None,
) -> None:
    """Copy a shipped example (its spec and taskwork) into a folder, to run it or start from it.

    bite example formation my-team, then bite run my-team/formation.yaml. Every command that
    takes a spec also takes a shipped example's name: bite run formation. Exit 2 for an unknown
    name or a folder that cannot take the copy (nothing is overwritten).
    """
    from bite.errors import ExampleError
    from bite.spec.shipped import copy_example, example_names

    if name is None:
        print("shipped examples: " + (", ".join(example_names()) or "none found"))
        print("copy one with: bite example NAME [FOLDER]")
        return
    try:
        files = copy_example(name, folder or name)
    except ExampleError as exc:
        print(f"error: {exc}", file=sys.stderr)
        raise typer.Exit(EXIT_BAD_INPUT) from None
    spec = next(f for f in files if f.name == f"{name}.yaml")
    print(f"wrote {', '.join(str(f) for f in files)}")
    print(f"run it with: bite run {spec}")


@app.command()
def schema() -> None:
    """Print the JSON Schema of spec files (for editors)."""
    print(json.dumps(json_schema(), indent=2))


@app.command()
def drivers() -> None:
    """List the robot drivers installed (the bite.drivers entry points), what each drives, whether
    `bite run` can simulate a team of them, and what each lacks on this machine.

    Exit 0; a driver that cannot be loaded is listed with the reason.
    """
    for name in driver_names():
        try:
            found = plugin(name)
        except ConfigError as exc:
            print(f"{name:<10} cannot be loaded: {str(exc).partition(' - at ')[0]}")
            continue
        if found.fleet is not None:
            simulated = "bite run starts simulated robots of this kind"
        elif name == "kinematic":
            simulated = "bite run puts these robots in one simulated world"
        else:
            simulated = "bite run connects to the robots its options name"
        lack = found.check() if found.check is not None else None
        print(f"{name:<10} {found.summary}")
        print(f"{'':<10} {simulated}" + (f"; missing here: {lack}" if lack else ""))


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
    log_level: LogLevelOpt = "warning",
    json_out: Annotated[str | None, typer.Option("--json", help="Also write the summary as JSON to this file.")] = None,
    driver: Annotated[
        str,
        Opt(
            "--driver",
            help="The driver of robots the spec gives none: aibo (simulated AIBOs through the Tekkotsu adapter),"
            f" kinematic, or any of {', '.join(driver_names())} (`bite drivers` lists them); drivers that"
            " simulate a team start their simulators.",
        ),
    ] = "aibo",
    player_prefix: Annotated[str | None, Opt("--player-prefix", help=player_cli.PREFIX_HELP)] = None,
    model: Annotated[str, Opt("--model", help="Simulated AIBO model: ERS-7, ERS-210 or ERS-220.")] = "ERS-7",
    flavor: Annotated[str, Opt("--flavor", help="Simulated Tekkotsu version: 2.4, 4.x or 5.x.")] = "5.x",
    noise: Annotated[str, Opt("--noise", help="Perception noise: relative distance, bearing (rad).")] = "0,0",
    seed: Annotated[int, Opt("--seed", help="Seed of the perception noise.")] = 0,
    plot: Annotated[
        str | None, Opt("--plot", help="Write a picture of the robots' paths to this file (.png, .svg, .pdf, ...).")
    ] = None,
    record: Annotated[
        str | None, Opt("--record", help="Record the mission (messages, states, decisions, poses) into this MCAP file.")
    ] = None,
    monitor: Annotated[bool, Opt("--monitor", help="Show the team live on a local web page while it runs.")] = False,
    monitor_port: Annotated[
        int, Opt("--monitor-port", min=0, max=65535, help="The monitor page's port (0: any free one).")
    ] = 8765,
    monitor_keep: Annotated[
        bool,
        Opt(
            "--monitor-keep",
            help="Keep the monitor page up after the mission (summary and files are written then) until Ctrl-C.",
        ),
    ] = False,
) -> None:
    """Run the whole team on this machine: an embedded Zenoh router and one agent per robot.

    Shows live which behavior each robot executes and which interaction runs, then a summary.
    Exit 0 when every robot finished; 1 when one failed or an output could not be written; 2 for a
    bad spec or option (refused before anything starts); 130 on Ctrl-C, 143 on SIGTERM.
    """
    configure_logging(log_level)
    team = team_or_exit(spec, config)
    fleet, problems = _fleet(driver, model, flavor, noise, seed)
    problems += player_cli.use_prefix(player_prefix) + _drivers_problems(team, driver)
    if plot:
        from bite.team.plot import plot_file

        plot, why = plot_file(plot)
        if why:
            problems.append(f"--plot {plot}: {why}")
        if processes and driver == "kinematic":
            problems.append(
                "--plot draws the world of this process: with --processes and --driver kinematic each agent"
                " simulates its own; leave out --processes, or use --driver aibo (the simulated AIBOs' world)"
            )
    if monitor_keep and not monitor:
        problems.append("--monitor-keep keeps the monitor page up: give --monitor too")
    outputs = ((json_out, "--json"), (plot, "--plot"), (record, "--record"))
    problems += [p for p in (file_problem(path, flag) for path, flag in outputs) if p]
    drive: dict[str, object] = {"kind": driver}
    if driver == "aibo":
        drive.update(model=model, flavor=flavor)
    if not problems:
        try:
            template = team_config(team, driver=drive, speed=speed, log_level=agent_log_level(log_level))
        except ConfigError as exc:
            problems.append(flag_error(str(exc)))
    if problems:
        for p in problems:
            print(f"error: {p}", file=sys.stderr)
        raise typer.Exit(EXIT_BAD_INPUT)
    display = TeamDisplay(team.robots)
    finished: list[int] = []  # the exit code, once the mission is reported
    reporting: list[bool] = []  # the mission ended: a Ctrl-C from here on stops no robot
    worlds: list[KinematicWorld] = []  # the simulated world, once the run made it (to plot a stopped run)
    started = time.monotonic()

    def finish(report: TeamReport) -> None:
        """The summary and every output file, as soon as the mission ends (the page may stay)."""
        reporting.append(True)
        display.close()
        print()
        print(summary(report, debug=log_level == "debug"))
        written = write_run_outputs(report, team, json_out=json_out, plot=plot, record=record)
        for w in written:
            print(w.line if w.ok else f"error: {w.line}", file=sys.stdout if w.ok else sys.stderr)
        finished.append(0 if report.ok and all(w.ok for w in written) else EXIT_FAILED)
        if monitor_keep:
            print("mission over; the monitor page stays up until Ctrl-C", file=sys.stderr, flush=True)

    try:
        with display:
            endpoints = tuple(listen or ()) or ((f"tcp/127.0.0.1:{free_port()}",) if monitor else ())

            async def mission() -> TeamReport:
                if record:
                    rep, _ = await record_team(
                        team,
                        record,
                        template=template,
                        on_state=display.update,
                        processes=processes,
                        listen=endpoints,
                        fleet=fleet,
                        on_world=worlds.append,
                    )
                    return rep
                return await run_team(
                    team,
                    template,
                    on_state=display.update,
                    processes=processes,
                    listen=endpoints,
                    fleet=fleet,
                    on_world=worlds.append,
                )

            if monitor:
                from bite.monitor import monitored

                def ready(url: str) -> None:
                    print(f"monitor on {url}", file=sys.stderr, flush=True)

                page = monitored(
                    team, mission, endpoints, port=monitor_port, ready=ready, keep=monitor_keep, on_result=finish
                )
                run_async(page)
            else:
                finish(run_async(mission()))
    except (KeyboardInterrupt, Terminated) as exc:
        if finished:  # the mission was over and reported; this closed the page kept after it
            raise typer.Exit(finished[0]) from None
        by, code = ("SIGTERM", EXIT_TERMINATED) if isinstance(exc, Terminated) else ("Ctrl-C", EXIT_INTERRUPTED)
        if reporting:  # the mission was over; the outputs were being written when this came
            print("\ninterrupted while writing the outputs: the mission itself had ended", file=sys.stderr)
        else:
            print("\nstopped: every robot was stopped and every session closed", file=sys.stderr)
            stopped = write_stopped_outputs(
                team,
                display.states,
                by,
                json_out=json_out,
                plot=plot,
                record=record,
                world=worlds[0] if worlds else None,
                wall_s=time.monotonic() - started,
                speed=speed,
            )
            for w in stopped:
                print(w.line if w.ok else f"error: {w.line}", file=sys.stderr)
        raise typer.Exit(code) from None
    except BusSetupError as exc:  # a bad --listen, a port in use: bad input, as under `bite router`
        print(f"error: {exc}", file=sys.stderr)
        raise typer.Exit(EXIT_BAD_INPUT) from None
    except BiteError as exc:
        if finished:  # the kept page failed after the mission was reported: the mission's code stands
            print(f"error: the monitor page stopped: {exc}", file=sys.stderr)
            raise typer.Exit(finished[0]) from None
        print(f"error: {exc}", file=sys.stderr)
        raise typer.Exit(EXIT_BAD_INPUT if isinstance(exc, MonitorError) else EXIT_FAILED) from None
    raise typer.Exit(finished[0])


def agent_log_level(level: str) -> str:
    """The agents' log level under ``bite run``: as asked when it is one of the four, else warning."""
    return level if level in ("debug", "info", "warning", "error") else "warning"


def _fleet_or_exit(driver: str, model: str, flavor: str, noise: str, seed: int) -> FleetConfig:
    fleet, problems = _fleet(driver, model, flavor, noise, seed)
    if problems:
        for p in problems:
            print(f"error: {p}", file=sys.stderr)
        raise typer.Exit(EXIT_BAD_INPUT)
    return fleet


def _drivers_problems(team: Team, default: str) -> list[str]:
    """What keeps the team's drivers from running here: each driver the team uses (the spec's per
    robot, else ``default``) that has a fleet and says what it lacks (a simulator to install)."""
    kinds = {(team.driver_for(r) or DriverChoice(default)).kind for r in team.robots}
    out = []
    for kind in sorted(kinds):
        try:
            found = plugin(kind)
        except ConfigError:
            continue  # named by _fleet (the flag) or by the spec's check (a robot's driver)
        lack = found.check() if found.check is not None else None
        if lack:
            out.append(f"driver {kind}: {lack}")
    return out


def _fleet(driver: str, model: str, flavor: str, noise: str, seed: int) -> tuple[FleetConfig, list[str]]:
    """The simulated fleet's settings, and what is wrong with the options."""
    problems = []
    if driver not in driver_names():
        near = difflib.get_close_matches(driver, driver_names(), n=1)
        hint = f" (did you mean {near[0]}?)" if near else ""
        problems.append(f"--driver must be one of {', '.join(driver_names())}, not {driver!r}{hint}")
    if model not in MODELS:
        problems.append(f"--model must be one of {', '.join(MODELS)}, not {model!r}")
    if flavor not in FLAVORS:
        problems.append(f"--flavor must be one of {', '.join(FLAVORS)}, not {flavor!r}")
    try:
        d, b = (float(v) for v in noise.split(","))
    except ValueError:
        problems.append(f"--noise takes two numbers, e.g. 0.05,0.02, not {noise!r}")
        d = b = 0.0
    return FleetConfig(model=model, flavor=flavor, noise=(d, b), seed=seed), problems


@app.command()
def router(
    listen: Annotated[
        list[str] | None, typer.Option("--listen", help="Endpoint to listen on, e.g. tcp/127.0.0.1:7447 (repeatable).")
    ] = None,
    config_file: Annotated[str | None, typer.Option("--config", help="A zenoh router config file (json5).")] = None,
    connect: Annotated[
        list[str] | None,
        typer.Option("--connect", help="Another router to link to, e.g. tcp/10.0.2.1:7447 (repeatable; a mesh)."),
    ] = None,
) -> None:
    """Run a Zenoh router that agents join (bite-agent --connect ENDPOINT). Ctrl-C stops it.

    It listens on tcp/127.0.0.1:7447 unless --listen or --config says otherwise, and links to the
    routers --connect names (one router per site makes a mesh; a link whose far end is down is
    retried). Exit 0 when a service manager stops it (SIGTERM), 130 on Ctrl-C, 2 for a bad
    endpoint or config.
    """
    endpoints = tuple(listen or ()) or (() if config_file else ("tcp/127.0.0.1:7447",))
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    try:
        with Router(endpoints, config_file, tuple(connect or ())) as r:
            links = f", linked to {', '.join(connect)}" if connect else ""
            where = ", ".join(r.endpoints) or "(from config)"
            print(f"router listening on {where}{links}; Ctrl-C stops it", flush=True)
            while not stop.wait(0.5):
                pass
    except KeyboardInterrupt:
        raise typer.Exit(EXIT_INTERRUPTED) from None
    except BusSetupError as exc:  # a malformed endpoint, a missing certificate, a port in use
        print(f"error: {exc}", file=sys.stderr)
        raise typer.Exit(EXIT_BAD_INPUT) from None
    except BiteError as exc:
        print(f"error: {exc}", file=sys.stderr)
        raise typer.Exit(EXIT_FAILED) from None


@app.command("aibo-sim")
def aibo_sim(
    robots: Annotated[
        int | None, Opt("--robots", min=1, max=250, help="How many simulated AIBOs (default 3; not with --spec).")
    ] = None,
    spec: Annotated[
        str | None, Opt("--spec", help="Name and place the robots as this spec's robots (as many as it has).")
    ] = None,
    model: Annotated[str, Opt("--model", help="ERS-7, ERS-210 or ERS-220.")] = "ERS-7",
    flavor: Annotated[str, Opt("--flavor", help="Tekkotsu version: 2.4, 4.x or 5.x.")] = "5.x",
    speed: Annotated[float, Opt("--speed", min=0.1, max=100.0, help="The world runs this many times faster.")] = 1.0,
    block: Annotated[str, Opt("--block", help="Robot i listens on BLOCK.i (a 127.x.y loopback block).")] = "127.0.1",
    port_offset: Annotated[int, Opt("--port-offset", help="Add this to every Tekkotsu port.")] = 0,
    noise: Annotated[str, Opt("--noise", help="Perception noise: relative distance, bearing (rad).")] = "0,0",
    seed: Annotated[int, Opt("--seed", help="Seed of the perception noise.")] = 0,
    bind: Annotated[
        str | None, Opt("--bind", help="Serve every robot on this address instead (robot i's ports + i * stride).")
    ] = None,
    port_stride: Annotated[int, Opt("--port-stride", help="With --bind: port distance between robots.")] = 100,
) -> None:
    """Run simulated AIBOs in one shared 2D world, each on its own loopback address; Ctrl-C stops them."""
    from bite.agent.assembly import start_pose

    base = _fleet_or_exit("aibo", model, flavor, noise, seed)
    parts = block.split(".")
    if len(parts) != 3 or parts[0] != "127" or not all(p.isdigit() and int(p) < 256 for p in parts):
        print(f"error: --block must be a 127.x.y loopback block, not {block!r}", file=sys.stderr)
        raise typer.Exit(EXIT_BAD_INPUT)
    colors: dict[str, str | None] = {}  # camera markers: the spec's colours, else spare ones
    if spec is not None and robots is not None:
        print("error: give --robots N or --spec SPEC (its robots), not both", file=sys.stderr)
        raise typer.Exit(EXIT_BAD_INPUT)
    if spec is not None:
        team = team_or_exit(spec, None)
        placed = [(r, start_pose(team, r)) for r in team.robots]
        colors = {r: a.get("color") for r, a in team.attributes().items()}
    else:
        names = [chr(ord("a") + i) if i < 26 else f"r{i + 1}" for i in range(robots or 3)]
        placed = [(n, (0.0, 600.0 * i, 0.0)) for i, n in enumerate(names)]
    config = FleetConfig(
        model=base.model,
        flavor=base.flavor,
        block=block,
        ports=PORTS.shifted(port_offset),
        speed=speed,
        noise=base.noise,
        seed=seed,
        bind=bind,
        stride=port_stride,
    )
    fleet = SimFleet(placed, config, colors)

    async def serve() -> None:
        try:
            await fleet.start()
        except OSError as exc:
            await fleet.close()
            print(f"error: cannot listen: {exc}", file=sys.stderr)
            raise typer.Exit(EXIT_BAD_INPUT) from None
        for name, sim in fleet.sims.items():
            print(
                f"{name}: {config.model} (Tekkotsu {config.flavor}) on {sim.host}, port {sim.ports.controller}",
                flush=True,
            )
        print(f"world running at x{speed:g}; Ctrl-C stops it", flush=True)
        try:
            await fleet.world.run()
        finally:
            await fleet.close()

    try:
        run_async(serve())
    except KeyboardInterrupt:
        raise typer.Exit(EXIT_INTERRUPTED) from None
    except Terminated:
        raise typer.Exit(EXIT_TERMINATED) from None


@app.command()
def experiment(
    spec: SpecArg,
    runs: Annotated[int, Opt("--runs", min=1, max=100, help="Runs per configuration.")] = 5,
    configs: Annotated[str | None, Opt("--configs", help="Configurations, comma separated (default: all).")] = None,
    speed: Annotated[float, Opt("--speed", min=0.5, max=100.0, help="Simulated time scale.")] = 5.0,
    out: Annotated[str, Opt("--out", help="Folder for experiment.csv and experiment.png.")] = "experiment-out",
    link: Annotated[
        str | None,
        Opt("--link", help="Put each robot behind a link proxy: loopback, wifi-80211b or lossy (default: none)."),
    ] = None,
) -> None:
    """Run every configuration N times with simulated AIBOs; write a CSV, a PNG and a table of means."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    from bite.chaos.linkprofile import LinkProfile, link_profile
    from bite.team.experiment import (
        CsvLog,
        plot_experiment,
        run_experiment,
        runs_label,
        selected_configurations,
        summary_table,
    )
    from bite.team.outputs import folder_problem

    configure_logging("error")
    team = team_or_exit(spec, None)
    problems = []
    profile: LinkProfile | None = None
    if link:
        try:
            profile = link_profile(link)
        except ConfigError as exc:
            problems.append(f"--link: {exc}")
    try:
        names = selected_configurations(team, configs)
    except ConfigError as exc:
        problems.append(str(exc))
    problems += [p for p in [folder_problem(out, "--out")] if p]
    if problems:
        for p in problems:
            print(f"error: {p}", file=sys.stderr)
        raise typer.Exit(EXIT_BAD_INPUT)
    folder = Path(out)
    columns = [TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn()]
    csv_file = folder / "experiment.csv"
    with CsvLog(csv_file) as log:  # each run's row as it finishes: an interrupted experiment keeps them
        try:
            with Progress(*columns, transient=False) as bar:
                what = f"{len(names)} configuration{'s' if len(names) != 1 else ''} x {runs_label(runs)}"
                task = bar.add_task(what, total=len(names) * runs)

                def advance(config: str, run: int) -> None:
                    bar.update(task, advance=1, description=f"configuration {config}, run {run}/{runs}")
                    if not sys.stdout.isatty():  # no live bar off a terminal: one line per run instead
                        done = int(bar.tasks[0].completed)
                        print(f"run {done}/{len(names) * runs} done: configuration {config}, run {run}", flush=True)

                experiment_runs = run_experiment(
                    team.file, names, runs, speed=speed, progress=advance, link=profile, on_row=log.write
                )
                rows = run_async(experiment_runs)
        except (KeyboardInterrupt, Terminated) as exc:
            kept = f"the {log.rows} finished run(s) are in {csv_file}" if log.rows else "no run had finished"
            print(f"\nstopped: the experiment was interrupted; {kept}", file=sys.stderr)
            raise typer.Exit(EXIT_TERMINATED if isinstance(exc, Terminated) else EXIT_INTERRUPTED) from None
    if profile is not None:
        print(f"link {profile.describe()}")
    print(summary_table(rows))
    try:
        plot_experiment(rows, folder / "experiment.png", f"{team.spec.mission}: {runs_label(runs)} per configuration")
        print(f"\nwrote {csv_file} and {folder / 'experiment.png'}")
    except ImportError:
        print(f"\nwrote {csv_file} (the PNG needs matplotlib)")
    raise typer.Exit(0 if all(r.success for r in rows) else EXIT_FAILED)


@app.command("inspect")
def inspect_cmd(
    recording: Annotated[str, typer.Argument(help="A recording made with --record (an MCAP file).")],
    json_out: Annotated[bool, Opt("--json", help="Print the inspection as JSON instead.")] = False,
    spec: Annotated[
        str | None, Opt("--spec", help="The team spec: imports its protocols, so their messages are decoded.")
    ] = None,
) -> None:
    """Summarize a recording: each decision (who committed what, agreement), message counts, timing.

    Messages of a protocol of the user's are decoded given --spec (its protocols are imported, as
    the agents do); without it they are counted by type all the same, marked not decoded.
    """
    from bite.record import format_inspection, inspect_recording

    if spec is not None:
        team_or_exit(spec, None)  # its protocols' message types register themselves on import
    try:
        ins = inspect_recording(recording)
    except BiteError as exc:
        print(f"error: {exc}", file=sys.stderr)
        raise typer.Exit(EXIT_BAD_INPUT) from None
    print(json.dumps(ins.to_json(), indent=2) if json_out else format_inspection(ins))


deploy = typer.Typer(
    help="Deployment files: lint a router config, make lab certificates, generate configs.",
    context_settings=HELP_OPTIONS,
)


@app.command()
def chaos(
    spec: SpecArg,
    config: ConfigOpt = None,
    faults: Annotated[
        str | None,
        Opt(
            "--faults",
            help="Comma separated, from: kill, pause, partition, delay, loss, router-restart, "
            "forge, flood, duplicate, site-cut, none (default: all; with --quick: kill, pause, forge).",
        ),
    ] = None,
    runs: Annotated[int, Opt("--runs", min=1, max=100, help="Runs per fault (seeds --seed, --seed + 1, ...).")] = 5,
    seed: Annotated[int, Opt("--seed", help="Seed of the first run; a failing run replays with its own seed.")] = 0,
    out: Annotated[str, Opt("--out", help="Folder for each run's history, logs and violations.")] = "chaos-out",
    quick: Annotated[bool, Opt("--quick", help="A few faults, one run each (a minute or two).")] = False,
    driver: Annotated[str, Opt("--driver", help="kinematic, or aibo (simulated AIBOs via the adapter).")] = "kinematic",
    speed: Annotated[float, Opt("--speed", min=0.5, max=100.0, help="Simulated time scale.")] = 5.0,
    link: Annotated[str, Opt("--link", help="Every agent's link: loopback, wifi-80211b or lossy.")] = "loopback",
    cap: Annotated[
        float | None,
        Opt(
            "--cap",
            min=5.0,
            help="Seconds a run may take before its agents count as hung (default: from the spec's bounds).",
        ),
    ] = None,
    span: Annotated[
        float | None,
        Opt(
            "--span",
            min=0.1,
            help="Seconds the mission runs undisturbed; faults start within it (default: measured first).",
        ),
    ] = None,
    grace: Annotated[float, Opt("--grace", min=0.0, help="Seconds added to timeout + lease in the bounds.")] = 2.0,
    lab: Annotated[
        bool,
        Opt("--lab", help="Lab mode: a fresh PKI, a router with mutual TLS and the ACL, agents with certificates."),
    ] = False,
) -> None:
    """Run the team under injected faults, record every robot's history, check the invariants.

    Prints fault x invariant x runs x violations and the seed of every failing run. Exit 0 when
    no run broke an invariant, 1 when one did, 2 for bad options.
    """
    from bite.chaos import FAULTS, QUICK, RunResult, link_profile, replay_command, run_chaos, run_lines, write_result
    from bite.team.outputs import folder_problem

    configure_logging("error")
    team = team_or_exit(spec, config)
    names = [f for f in faults.split(",") if f] if faults else list(QUICK if quick else FAULTS)
    problems = [f"unknown fault {f!r} (known: {', '.join(FAULTS)})" for f in names if f not in (*FAULTS, "none")]
    if lab and "site-cut" in names:  # its mesh of site routers is plain TCP
        if faults:
            problems.append("site-cut runs on a mesh of plain routers: not with --lab")
        names.remove("site-cut")
    if driver not in ("aibo", "kinematic"):  # the chaos runner simulates these two
        problems.append(f"--driver must be aibo or kinematic, not {driver!r}")
    try:
        profile = link_profile(link)
    except ConfigError as exc:
        problems.append(str(exc))
    if lab:
        try:
            import cryptography  # noqa: F401  (the lab PKI is made with it)
        except ImportError:
            problems.append("--lab makes a PKI per run and needs the cryptography package: pip install 'bite[lab]'")
    problems += [p for p in [folder_problem(out, "--out")] if p]
    if problems:
        for p in problems:
            print(f"error: {p}", file=sys.stderr)
        raise typer.Exit(EXIT_BAD_INPUT)
    template = team_config(team, driver={"kind": driver}, speed=speed, log_level="warning")
    n = 1 if quick else runs
    folder = Path(out)
    cfg = f" --config {config}" if config else ""
    print(
        f"bite chaos {spec}{cfg}: configuration {team.configuration or '(as written)'}, "
        f"{len(names)} fault(s) x {n} run(s), "
        f"seeds from {seed}, link {profile.name}, {'lab mode (mutual TLS + ACL)' if lab else 'plain router'}",
        flush=True,
    )

    def progress(r: RunResult) -> None:
        for line in run_lines(r):
            print(line, flush=True)

    chaos_runs = run_chaos(
        team,
        template,
        names,
        n,
        seed,
        folder,
        cap_s=cap,
        grace_s=grace,
        link=profile,
        progress=progress,
        lab=lab,
        span_s=span,
    )
    try:
        result = run_async(chaos_runs)
    except (KeyboardInterrupt, Terminated) as exc:
        print("\nstopped: the chaos run was interrupted; finished runs are in the output folder", file=sys.stderr)
        raise typer.Exit(EXIT_TERMINATED if isinstance(exc, Terminated) else EXIT_INTERRUPTED) from None
    write_result(result, folder)
    span_text = f"{result.span_s:g} s" if result.span_s else "not measured (faults at 0.5-3 s)"
    print(f"\nmission span {span_text}, cap {result.cap_s:g} s per run")
    print()
    print(result.table())
    print()
    print(result.figures())
    for r in result.runs:
        if r.violations or r.not_applied:
            shape: dict[str, object] = {"driver": driver, "speed": speed, "link": link, "cap": r.cap_s, "grace": grace}
            if result.span_s:
                shape["span"] = result.span_s
            again = replay_command(spec, config, lab, r.plan.fault, r.plan.seed, shape, folder / "replay")
            print(f"replay: {again}  ({r.folder})")
    raise typer.Exit(0 if result.ok else EXIT_FAILED)


app.add_typer(deploy, name="deploy")


@deploy.command("check")
def deploy_check(config_file: Annotated[str, typer.Argument(help="A zenoh router config (json5).")]) -> None:
    """Refuse an insecure lab config: multicast on, plain TCP, no mTLS, no ACL, wildcard subjects, no size bound."""
    from bite.bus.lint import lint_config

    problems = lint_config(config_file)
    if problems:
        print(f"{config_file}: {len(problems)} problem{'s' if len(problems) != 1 else ''}:", file=sys.stderr)
        for p in problems:
            print(f"  {p}", file=sys.stderr)
        raise typer.Exit(EXIT_BAD_INPUT)
    print(f"{config_file}: ok (mutual TLS, deny-by-default ACL, multicast off, bounded messages)")


@deploy.command("certs")
def deploy_certs(
    spec: SpecArg,
    out: Annotated[str, Opt("--out", help="Folder for the CA, router, robot and operator certificates.")] = "certs",
    routers: Annotated[str, Opt("--routers", help="Router names, comma separated (one certificate each).")] = "router",
    hosts: Annotated[str, Opt("--hosts", help="Names and addresses routers answer on, comma separated.")] = (
        "localhost,127.0.0.1"
    ),
    days: Annotated[int, Opt("--days", min=1, help="Validity in days.")] = 365,
) -> None:
    """Make a lab CA and one certificate per router, robot (CN = robot id) and operator."""
    try:
        from bite.deploy import make_certs

        team = team_or_exit(spec, None)
        files = make_certs(Path(out), team.robots, routers=routers.split(","), hosts=hosts.split(","), days=days)
    except ImportError:
        print(
            "error: certificates need the cryptography package: in a clone, pip install -e '.[lab]' "
            "(or pip install 'bite[lab]')",
            file=sys.stderr,
        )
        raise typer.Exit(EXIT_BAD_INPUT) from None
    print(f"wrote {len(files)} files to {out}/ (keep ca.key offline; each robot gets ca.pem and its own pair)")


@deploy.command("lab-config")
def deploy_lab_config(
    spec: SpecArg,
    out: Annotated[str, Opt("--out", help="Folder for router.json5 and agent-<robot>.json5.")] = ".",
    certs: Annotated[str, Opt("--certs", help="Where the certificates are, as router and agents see it.")] = "certs",
    listen: Annotated[str, Opt("--listen", help="The router's TLS endpoint.")] = "tls/127.0.0.1:7447",
    connect: Annotated[str, Opt("--connect", help="Where agents reach the router.")] = "tls/localhost:7447",
    mesh: Annotated[str, Opt("--mesh", help="Other rooms' routers to connect to, comma separated.")] = "",
    name: Annotated[str, Opt("--name", help="This router's certificate name.")] = "router",
    trunk: Annotated[str, Opt("--trunk", help="Certificate names of meshed routers, comma separated.")] = "",
) -> None:
    """Write a secured router config for the spec's robots and a matching client config per robot."""
    from bite.deploy import write_lab_configs
    from bite.team.outputs import folder_problem

    team = team_or_exit(spec, None)
    problem = folder_problem(out, "--out")
    if problem:
        print(f"error: {problem}", file=sys.stderr)
        raise typer.Exit(EXIT_BAD_INPUT)
    peers, others = [m for m in mesh.split(",") if m], [t for t in trunk.split(",") if t]
    router_file = write_lab_configs(team, Path(out), certs, listen, connect, mesh=peers, name=name, trunk=others)
    print(
        f"wrote {router_file}, {len(team.robots)} agent configs and operator.json5; "
        f"check with: bite deploy check {router_file}"
    )


@deploy.command("compose")
def deploy_compose(
    spec: SpecArg,
    spec_in_image: Annotated[str, Opt("--spec-in-image", help="The spec's path inside the image.")] = (
        "/app/examples/formation/formation.yaml"
    ),
    speed: Annotated[float, Opt("--speed", help="Simulated time scale.")] = 1.0,
) -> None:
    """Print a docker-compose file: a zenoh router, the simulated AIBOs, one agent per robot of the spec."""
    import yaml

    from bite.deploy import compose

    team = team_or_exit(spec, None)
    print(f"# generated by: bite deploy compose {spec}   (the robots come from the spec)")
    print("# Works with Compose v1 (docker-compose 1.29) and v2 (docker compose). Run the mission to its end:")
    print("#   sh deployments/test-compose.sh      (builds once, waits for every agent, checks exit codes, tears down)")
    print(yaml.safe_dump(compose(team, spec_in_image, speed=speed), sort_keys=False), end="")


mesh_cli.register(deploy)
player_cli.register(app)
ros2_cli.register(app)
unwrap_help(app)


def main() -> None:
    """Entry point of ``bite``."""
    app()


if __name__ == "__main__":
    main()
