"""Benchmark: what each agent receives on a team of squads, as the team grows.

The spec (:func:`spec`): N robots split by SF2 into squads of 5; each squad takes three SF8 votes
among itself, then ends by S3 among itself; nothing team-wide follows the split. A squad
member needs about the same traffic whatever N is: its squad's votes and its squad's S3. What
it receives beyond that grows with the team, not with its squad.

``python -m bench.squads --n 10 40`` runs the team in one process (one zenoh session shared by
the agents through the hub, as ``bite run`` does; the counts are the agents' own bus counters,
so a message handed over in Python counts as one zenoh would have delivered) and prints per
robot: team messages received and decoded (``received`` minus states), robot states received
(all of them, and "working": those heard once its mission started, final states left out, since
a robot hears every state while it joins and every final state goes to the whole team), and the
decide time, with their ratio to the smallest N measured in the same run.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import statistics
import tempfile
from pathlib import Path
from typing import Any

import msgspec

from bite.assembly import freeze_startup, open_agent
from bite.bus import Router
from bite.logs import configure_logging
from bite.robots import KinematicWorld
from bite.spec import load_team
from bite.team import team_config

from .common import table

__all__ = ["TASKS", "main", "run", "spec"]

SQUAD = 5
VOTES = 3
DONE = '"squads_tasks:Done"'
TASKS = """\
from bite import Taskwork


class Done(Taskwork):
    async def run(self):
        return
"""  # squads_tasks.py, beside the spec: a behavior that ends as soon as it starts


def spec(n: int, squad: int = SQUAD) -> str:
    """The squads spec for ``n`` robots (``n`` a multiple of ``squad``; :data:`TASKS` beside it as
    ``squads_tasks.py``)."""
    if n % squad:
        raise ValueError(f"n={n} is not a multiple of the squad size {squad}")
    k = n // squad
    robots = ", ".join(f"{{id: r{i:03d}}}" for i in range(n))
    lines = [
        f"mission: squads{n}",
        f"robots: [{robots}]",
        "start: split",
        "behaviors:",
        f"  split: {{team: true, children: [{', '.join(f's{j}' for j in range(k))}], allocate: SF2}}",
    ]
    for j in range(k):
        q = f"s{j}"
        lines.append(f"  {q}: {{team: true, members: {squad}, children: [{q}v0], terminate: S3}}")
        for v in range(VOTES):
            here = [f"{q}v0"] if v == 0 else [f"{q}v{v}a", f"{q}v{v}b"]
            after = [f"{q}v{v + 1}a", f"{q}v{v + 1}b"] if v + 1 < VOTES else [f"{q}ea", f"{q}eb"]
            for b in here:
                lines.append(f"  {b}: {{team: true, taskwork: {DONE}, next: [{', '.join(after)}], decide: SF8}}")
        lines.append(f"  {q}ea: {{team: true, taskwork: {DONE}}}")
        lines.append(f"  {q}eb: {{team: true, taskwork: {DONE}}}")
    return "\n".join(lines) + "\n"


async def _run(n: int, within: float) -> list[dict[str, Any]]:
    """One in-process team of ``n``; per robot its status and counters."""
    with tempfile.TemporaryDirectory(prefix="bite-squads-") as tmp:
        path = Path(tmp) / "squads.yaml"
        path.write_text(spec(n))
        (Path(tmp) / "squads_tasks.py").write_text(TASKS)
        team = load_team(path)
        async with Router() as router:
            template = team_config(team, driver={"kind": "kinematic"}, speed=10)
            bus = msgspec.structs.replace(template.bus, connect=router.endpoints, share_session=True)
            world = KinematicWorld(speed=10)
            async with contextlib.AsyncExitStack() as stack:
                agents = [
                    await stack.enter_async_context(
                        open_agent(msgspec.structs.replace(template, robot=r, bus=bus), team, world=world)
                    )
                    for r in team.robots
                ]
                freeze_startup()
                async with asyncio.timeout(within), asyncio.TaskGroup() as tg:
                    ticker = tg.create_task(world.run(), name="world")
                    runs = [tg.create_task(a.run(), name=f"agent:{a.robot}") for a in agents]
                    reports = [await r for r in runs]
                    ticker.cancel()
                return [
                    {
                        "robot": a.robot,
                        "status": rep.status,
                        "error": rep.error,
                        "team_rx": a.bus.counters.received - a.bus.counters.state_received,
                        "state_rx": a.bus.counters.state_received,
                        # while working: not while joining (every state), not the final ones (to all)
                        "working_rx": a.bus.counters.state_received
                        - a.bus.counters.state_joining
                        - a.bus.counters.state_final,
                        "decide_s": rep.stats.decide_s,
                    }
                    for a, rep in zip(agents, reports, strict=True)
                ]


async def run(n: int, within: float = 120.0) -> dict[str, Any]:
    """The squads team of ``n`` robots in one process: medians and worst over its robots."""
    rows = await _run(n, within)
    failed = [r for r in rows if r["status"] != "done"]
    out: dict[str, Any] = {"n": n, "failed": len(failed)}
    if failed:
        out["errors"] = sorted({r["error"] for r in failed})[:3]
    for field in ("team_rx", "state_rx", "working_rx", "decide_s"):
        values = [r[field] for r in rows]
        out[field] = round(statistics.median(values), 4)
        out[f"{field}_max"] = max(values)
    return out


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(prog="python -m bench.squads", description=__doc__.split("\n\n")[0])
    p.add_argument("--n", type=int, nargs="+", default=[10, 40])
    args = p.parse_args(argv)
    configure_logging("error")
    results = [asyncio.run(run(n)) for n in args.n]
    base = results[0]
    rows = []
    for r in results:
        ratio = [
            round(r[f] / base[f], 2) if base[f] else "-" for f in ("team_rx", "state_rx", "working_rx", "decide_s")
        ]
        counts = [r["team_rx"], r["team_rx_max"], r["state_rx"], r["state_rx_max"], r["working_rx"], r["decide_s"]]
        rows.append([r["n"], r["failed"], *counts, *ratio])
    head = ["N", "failed", "team rx", "max", "states rx", "max", "working", "decide s", "team x", "states x"]
    head += ["working x", "decide x"]
    print(table("per robot: median and max; ratios of medians to the first N", head, rows))
    for r in results:
        if r.get("errors"):
            print(f"N={r['n']} errors: {r['errors']}")


if __name__ == "__main__":
    main()
