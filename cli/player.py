"""``bite stage-world``: the Stage world and Player configuration of a team, for running Player yourself."""

from __future__ import annotations

import os
import sys
from pathlib import Path
from typing import Annotated, Literal

import typer

from .common import EXIT_BAD_INPUT, team_or_exit

Opt = typer.Option


PREFIX_HELP = "Where Player/Stage is installed (DIR/bin/player); default: PLAYER_STAGE_PREFIX, PATH, /opt/player-stage."


def use_prefix(prefix: str | None) -> list[str]:
    """``bite run --player-prefix``: the Player fleet looks there (through PLAYER_STAGE_PREFIX, which
    this sets for this process); what is wrong with it, if anything."""
    if prefix is None:
        return []
    from bite.robots.player.fleet import find_player

    if find_player(prefix) is None:
        return [f"--player-prefix {prefix}: no executable {Path(prefix) / 'bin' / 'player'}"]
    os.environ["PLAYER_STAGE_PREFIX"] = prefix
    return []


def register(app: typer.Typer) -> None:
    """Add ``stage-world`` to ``app``."""
    app.command("stage-world")(stage_world)


def stage_world(
    spec: Annotated[str, typer.Argument(help="The team spec (YAML): its robots and start poses.")],
    out: Annotated[str, Opt("--out", "-o", help="The folder to write robots.world and robots.cfg into.")],
    port: Annotated[int, Opt("--port", min=1, max=65535, help="Robot i listens on PORT + i (or all on PORT).")] = 6665,
    layout: Annotated[
        str, Opt("--layout", help="ports: robot i on PORT + i, index 0; indices: all on PORT, robot i at index i.")
    ] = "ports",
    speed: Annotated[
        float, Opt("--speed", min=0.0, max=100.0, help="Simulated seconds per wall second (Stage's speedup).")
    ] = 1.0,
    player_prefix: Annotated[
        str | None, Opt("--player-prefix", help="Player/Stage's install prefix (for Stage's pioneer.inc).")
    ] = None,
    margin: Annotated[float, Opt("--margin", min=500.0, help="mm of arena around the start poses.")] = 8000.0,
) -> None:
    """Write the Stage world and Player cfg of SPEC's team: one pioneer2dx per robot (laser, fiducial,
    blobfinder) at its start pose. Run it with `player robots.cfg` in that folder; exit 2 on a bad spec."""
    from bite.agent.assembly import start_pose
    from bite.robots.player.fleet import DEFAULT_PREFIX, find_player, stage_includes
    from bite.robots.player.world import stage_robots, write_stage_world

    if layout not in ("ports", "indices"):
        print(f"error: --layout {layout}: must be ports or indices", file=sys.stderr)
        raise typer.Exit(EXIT_BAD_INPUT)
    team = team_or_exit(spec, None)
    binary = find_player(player_prefix)
    includes = stage_includes(binary) if binary else str(Path(player_prefix or DEFAULT_PREFIX) / "share/stage/worlds")
    robots = stage_robots(team.robots, {r: start_pose(team, r) for r in team.robots}, team.attributes())
    lay: Literal["ports", "indices"] = "indices" if layout == "indices" else "ports"
    try:
        world, cfg = write_stage_world(Path(out), robots, port=port, layout=lay, speedup=speed, includes=includes)
    except OSError as exc:
        print(f"error: --out {out}: {exc.strerror or exc}", file=sys.stderr)
        raise typer.Exit(EXIT_BAD_INPUT) from None
    print(f"wrote {world} and {cfg}; run: cd {out} && player robots.cfg")
    for i, r in enumerate(robots):
        p, k = (port, i) if lay == "indices" else (port + i, 0)
        agent = f"bite-agent ... --driver player --player 127.0.0.1:{p}:{k}"
        print(f"  {r.id}: fiducial {r.fiducial}, colour {r.color}: {agent}")
