"""``bite deploy mesh-config``: the routers of several sites, linked into one mesh, and their robots."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Annotated

import typer

from .common import EXIT_BAD_INPUT, team_or_exit

__all__ = ["register"]

Opt = typer.Option


def mesh_config(
    spec: Annotated[str, typer.Argument(help="The team spec (YAML).")],
    sites: Annotated[
        str,
        Opt(
            "--sites",
            help="Sites as NAME=tls/HOST:PORT, comma separated: each site's router name (its certificate)"
            " and where the other sites and its robots reach it.",
        ),
    ],
    place: Annotated[
        str, Opt("--place", help="Robots' sites as ROBOT=SITE, comma separated; the others go round-robin.")
    ] = "",
    out: Annotated[str, Opt("--out", help="Folder for one sub-folder per site.")] = ".",
    certs: Annotated[str, Opt("--certs", help="Where the certificates are, as routers and agents see it.")] = "certs",
    bind: Annotated[str, Opt("--bind", help="The address every router listens on (its port is its site's).")] = (
        "0.0.0.0"
    ),
) -> None:
    """Write a secured router per site, linked into one mesh, and the configs of each site's robots.

    Every router has the lab ACL (mutual TLS, deny by default, each robot speaks only for itself)
    and names the other sites' routers as trunks; each pair of sites gets one link. Make the
    certificates first, naming every site's router and host: bite deploy certs SPEC
    --routers hall,lab2 --hosts hall.lab.local,lab2.lab.local.
    """
    from bite.deploy import Site, mesh_configs, mesh_problems

    team = team_or_exit(spec, None)
    problems = []
    parsed = []
    for item in (s for s in sites.split(",") if s):
        name, eq, endpoint = item.partition("=")
        if not eq or not name:
            problems.append(f"--sites: {item!r} is not NAME=tls/HOST:PORT")
        else:
            parsed.append(Site(name.strip(), endpoint.strip()))
    placed: dict[str, str] = {}
    for item in (p for p in place.split(",") if p):
        robot, eq, site = item.partition("=")
        if not eq:
            problems.append(f"--place: {item!r} is not ROBOT=SITE")
        else:
            placed[robot.strip()] = site.strip()
    problems += mesh_problems(team, parsed, placed) if not problems else []
    if problems:
        for p in problems:
            print(f"error: {p}", file=sys.stderr)
        raise typer.Exit(EXIT_BAD_INPUT)
    written = []
    for site, files in mesh_configs(team, certs, parsed, placed, bind=bind).items():
        folder = Path(out) / site
        folder.mkdir(parents=True, exist_ok=True)
        (folder / "router.json5").write_text(json.dumps(files["router"], indent=2) + "\n")
        for robot, cfg in files["agents"].items():
            (folder / f"agent-{robot}.json5").write_text(json.dumps(cfg, indent=2) + "\n")
        if files["operator"] is not None:
            (folder / "operator.json5").write_text(json.dumps(files["operator"], indent=2) + "\n")
        written.append(f"{site}/ ({', '.join(files['agents']) or 'no robots'})")
    print(f"wrote {', '.join(written)} under {out}; check each with: bite deploy check {out}/SITE/router.json5")


def register(deploy: typer.Typer) -> None:
    """Add ``mesh-config`` to ``bite deploy``."""
    deploy.command("mesh-config")(mesh_config)
