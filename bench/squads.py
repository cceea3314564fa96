"""The squads spec of the scale benchmark, and an in-process run of it: a team of N robots in squads of 5.

The team's first behavior allocates it into squads (SF2: no messages); each squad then takes three
SF8 votes among itself, one after the other, and ends by S3 among itself. Nothing team-wide follows
the first behavior, so what a squad member needs to hear is its own squad's traffic only: 15
votes and 5 S3 ``done``s (its own among them), whatever the size of the team. After its squad
ends, each robot lingers alone (``LINGER`` s, no interaction) before its mission ends, so the
squads overlap: without it a robot whose squad finished first would stop counting what the
other squads still send, and the counts would measure who finished first.

``python -m bench.squads --n 10 40`` runs the team in one process (one zenoh session shared by
the agents through the hub, as ``bite run`` does; the counts are the agents' own bus counters,
so a message handed over in Python counts as one zenoh would have delivered) and prints per
robot: team messages received and decoded (``received`` minus states), robot states received
(all of them, and "working": those heard once its mission started, final states left out, since
a robot hears every state while it joins and every final state goes to the whole team), and the
decide time, with their ratio to the smallest N measured in the same run. ``--spec N`` prints
the spec for N robots instead. ``python -m bench.scale`` runs it as processes too.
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

from bite.agent.assembly import freeze_startup, open_agent
from bite.bus import Router
from bite.logs import configure_logging
from bite.robots import KinematicWorld
from bite.spec import load_team
from bite.team.runner import team_config

from .common import table

__all__ = ["SQUAD", "TASKS", "VOTES", "main", "run", "spec", "squads_spec", "write_squads"]

SQUAD = 5
VOTES = 3  # SF8 votes per squad
LINGER = 1.0  # seconds each robot stays after its squad ended (robot time)

TASKS = """\
from bite import Taskwork


class Linger(Taskwork):
    \"\"\"Stay still for ``seconds`` of robot time, then end.\"\"\"

    async def run(self) -> None:
        await self.ctx.clock.sleep(float(self.ctx.params["seconds"]))
"""


def squads_spec(n: int) -> str:
    """The spec's YAML for ``n`` robots (ids r000, r001, ...; SF2 puts robots i, i + K, ... in squad i)."""
    if n < SQUAD or n % SQUAD:
        raise ValueError(f"a squads team has a multiple of {SQUAD} robots, not {n}")
    k = n // SQUAD
    lines = [
        f"# {n} robots in {k} squads of {SQUAD}: each squad takes {VOTES} SF8 votes among itself, then S3",
        "mission: squads",
        "robots:",
        *(f"  - {{id: r{i:03d}, start: [{(i // 10) * 600}, {(i % 10) * 600}, 0]}}" for i in range(n)),
        "start: squads",
        "behaviors:",
        f"  squads: {{team: true, children: [{', '.join(f'squad_{j}' for j in range(k))}], next: [linger]"
        + (", allocate: SF2}" if k > 1 else "}"),  # one squad: no allocation point
        f'  linger: {{taskwork: "squads_tasks:Linger", params: {{seconds: {LINGER}}}}}',
    ]
    ends = 'until: "true"'  # an atomic step that ends at once: its point comes straight after
    for j in range(k):
        lines.append(f"  squad_{j}: {{team: true, members: {SQUAD}, children: [v0_{j}], terminate: S3}}")
        lines.append(f"  v0_{j}: {{team: true, {ends}, next: [a1_{j}, b1_{j}], decide: SF8}}")
        for step in range(1, VOTES):
            for x in "ab":
                nxt = f"[a{step + 1}_{j}, b{step + 1}_{j}]"
                lines.append(f"  {x}{step}_{j}: {{team: true, {ends}, next: {nxt}, decide: SF8}}")
        for x in "ab":
            lines.append(f"  {x}{VOTES}_{j}: {{team: true, {ends}}}")
    lines += ["settings:", "  join_timeout: 120", "  mission_timeout: 300", ""]
    return "\n".join(lines)


def write_squads(folder: Path, n: int) -> Path:
    """Write the spec for ``n`` robots (and its taskwork, ``squads_tasks.py``) into ``folder``; its path."""
    (folder / "squads_tasks.py").write_text(TASKS)
    path = folder / f"squads-{n}.yaml"
    path.write_text(squads_spec(n))
    return path


spec = squads_spec  # the spec for n robots (its taskwork, TASKS, beside it as squads_tasks.py)


async def _run(n: int, within: float) -> list[dict[str, Any]]:
    """One in-process team of ``n``; per robot its status and counters."""
    with tempfile.TemporaryDirectory(prefix="bite-squads-") as tmp:
        team = load_team(write_squads(Path(tmp), n))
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
                        # while working: not the final ones
                        "working_rx": a.bus.counters.state_received - a.bus.counters.state_final,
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
    p.add_argument("--spec", type=int, metavar="N", help="print the spec for N robots and exit")
    args = p.parse_args(argv)
    if args.spec:
        print(squads_spec(args.spec), end="")
        return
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
