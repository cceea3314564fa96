"""``bite ros2-sim`` (simulated ROS 2 bases as rclpy nodes) and ``bite ros2-topics``."""

from __future__ import annotations

import asyncio
import sys
from typing import Annotated

import typer

from .common import EXIT_BAD_INPUT, EXIT_INTERRUPTED, EXIT_TERMINATED, Terminated, run_async, team_or_exit

__all__ = ["register"]

Opt = typer.Option


def _need_rclpy() -> None:
    from bite.robots.ros2 import check

    missing = check()
    if missing:
        print(f"error: {missing}", file=sys.stderr)
        raise typer.Exit(EXIT_BAD_INPUT)


def _domain_or_exit(domain: int | None) -> int:
    from bite.errors import ConfigError
    from bite.robots.ros2.runtime import domain_of

    try:
        return domain_of(domain)
    except ConfigError as exc:
        print(f"error: {exc}", file=sys.stderr)
        raise typer.Exit(EXIT_BAD_INPUT) from None


def ros2_sim(
    spec: Annotated[str, typer.Argument(help="The team spec: one base per robot, at its start pose.")],
    robot: Annotated[
        list[str] | None, Opt("--robot", help="Simulate only this robot (repeatable; default: every robot).")
    ] = None,
    domain: Annotated[
        int | None, Opt("--domain", min=0, max=232, help="ROS domain (default: ROS_DOMAIN_ID, else 0).")
    ] = None,
    speed: Annotated[float, Opt("--speed", min=0.1, max=100.0, help="The bases move this many times faster.")] = 1.0,
    rate: Annotated[float, Opt("--rate", min=1.0, max=200.0, help="Odometry messages per second per base.")] = 20.0,
    frame: Annotated[str, Opt("--frame", help="The frame of every base's odometry.")] = "map",
    scan: Annotated[bool, Opt("--scan", help="Also publish a laser scan per base on <ns>/scan.")] = False,
) -> None:
    """Simulate the spec's robots as differential-drive ROS 2 bases (real rclpy nodes), one namespace
    per robot (/<id>): Twist on cmd_vel in, Odometry on odom out (in the shared frame), within a
    small base's limits (0.22 m/s, 2.84 rad/s). Ctrl-C stops them."""
    from bite.agent.assembly import start_pose
    from bite.robots.ros2 import Ros2Sim

    team = team_or_exit(spec, None)
    unknown = [r for r in robot or () if r not in team.robots]
    if unknown:
        print(f"error: --robot {', '.join(unknown)}: not in {spec} (robots: {', '.join(team.robots)})", file=sys.stderr)
        raise typer.Exit(EXIT_BAD_INPUT)
    _need_rclpy()
    ros_domain = _domain_or_exit(domain)
    chosen = [r for r in team.robots if not robot or r in robot]
    sim = Ros2Sim(
        [(r, start_pose(team, r)) for r in chosen], domain=ros_domain, speed=speed, rate=rate, frame=frame, scan=scan
    )

    async def serve() -> None:
        await asyncio.to_thread(sim.start)
        try:
            for r in chosen:
                print(f"{r}: base on /{r}/cmd_vel, odometry on /{r}/odom ({frame}, {rate:g} Hz)", flush=True)
            print(f"ROS domain {ros_domain}, bases at x{speed:g}; Ctrl-C stops them", flush=True)
            await asyncio.Event().wait()
        finally:
            await asyncio.to_thread(sim.close)

    try:
        run_async(serve())
    except KeyboardInterrupt:
        raise typer.Exit(EXIT_INTERRUPTED) from None
    except Terminated:
        raise typer.Exit(EXIT_TERMINATED) from None


def ros2_topics(
    domain: Annotated[
        int | None, Opt("--domain", min=0, max=232, help="ROS domain (default: ROS_DOMAIN_ID, else 0).")
    ] = None,
    wait: Annotated[
        float, Opt("--wait", min=0.1, max=60.0, help="Seconds of discovery at most (it ends once the list holds).")
    ] = 3.0,
) -> None:
    """List the ROS 2 topics (and their types) seen in a domain, as `ros2 topic list -t` does, for a
    machine with the ROS 2 wheels but no ROS 2 installation. Discovery goes on until the list has
    held for a second with someone else's topic in it, or ``--wait`` seconds."""
    import time

    _need_rclpy()
    from bite.robots.ros2.link import _node
    from bite.robots.ros2.runtime import open_context

    ctx = open_context(_domain_or_exit(domain))
    try:
        node = _node("bite_topics", "/", ctx)
        deadline = time.monotonic() + wait
        topics: list[tuple[str, list[str]]] = []
        held_since = time.monotonic()
        while time.monotonic() < deadline:  # discovery runs on the middleware's own threads
            now = sorted(node.get_topic_names_and_types())
            if now != topics:
                topics, held_since = now, time.monotonic()
            elif time.monotonic() - held_since >= 1.0 and any(name not in _OWN for name, _ in topics):
                break
            time.sleep(0.1)
        for name, types in topics:
            print(f"{name} [{', '.join(types)}]")
        node.destroy_node()
    finally:
        ctx.try_shutdown()


_OWN = {"/parameter_events", "/rosout"}  # this command's own node has these


def register(app: typer.Typer) -> None:
    """Add ``ros2-sim`` and ``ros2-topics`` to ``app``."""
    app.command("ros2-sim")(ros2_sim)
    app.command("ros2-topics")(ros2_topics)
