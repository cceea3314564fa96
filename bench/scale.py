"""The scale benchmark: what a squad member receives and spends as the team grows.

``python -m bench.scale`` runs the squads spec (:mod:`bench.squads`: squads of 5, three SF8 votes
each, then S3; nothing team-wide after the first behavior) through :func:`bite.team.runner.run_team`,
as ``bite run`` does, and reads every robot's own counts from its report (the ``stats`` of
``bite run --json``):

- ``received``: team messages the robot's bus received and decoded (votes, ``done``s);
- ``received_states``: teammates' robot states it received;
- ``received_commits``: teammates' commits it received (each member's commits go to the next
  member in the ring of each instance's members, which compares them with its own; a robot's
  commits of the last 0.1 s go in one message);
- ``cpu_s``: the CPU seconds of its mission (a ``bite-agent`` process's own; in one process, an
  even share of that process's, see :mod:`bite.agent.telemetry`), per decision (its 5: the squads'
  allocation, 3 votes, S3);
- ``decide_s``: the time its 3 votes took, summed (wall clock).

Each is the mean over the team's robots (every robot is a squad member). The ratio configurations
(``ratios``) are N = 10 and 40 as processes (one ``bite-agent`` per robot, one router in this
process) and N = 10 and 100 with every agent in this process; each is given as a ratio to N = 10
of its kind, measured in the same run. ``--big`` adds the completion runs (N = 60 as processes,
with the time the 60 agents took to join, and N = 200 in this process). Nothing here asserts.

60 agent processes load a 2-core machine for a minute: run ``--big`` when the machine is yours.
``--quick`` runs N = 5 and 10 in this process only (seconds; the test suite uses it); ``--only
KIND:N`` (repeatable) runs just those configurations.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import re
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from bite.bus import RobotState
from bite.logs import configure_logging
from bite.spec import load_team
from bite.team.runner import TeamReport, run_team, team_config

from .common import machine, table
from .squads import write_squads

__all__ = ["main", "run", "run_one"]

RATIOS = (("processes", 10), ("processes", 40), ("in-process", 10), ("in-process", 100))
BIG = (("processes", 60), ("in-process", 200))
QUICK = (("in-process", 5), ("in-process", 10))
FIELDS = ("received", "received_states", "received_commits", "cpu_ms_per_decision", "decide_s")


async def run_one(folder: Path, n: int, processes: bool) -> dict[str, Any]:
    """One run of the squads spec with ``n`` robots; the mean per robot of each count."""
    team = load_team(write_squads(folder, n))
    template = team_config(team, driver="kinematic", log_level="error")
    loop = asyncio.get_running_loop()
    t0 = loop.time()
    running: dict[str, float] = {}  # robot -> when its first state of the mission arrived

    async def started(endpoints: tuple[str, ...]) -> None:
        nonlocal t0
        t0 = loop.time()  # the router listens: the agents start now

    def seen(state: RobotState) -> None:
        if state.status in ("running", "done") and state.sender not in running:
            running[state.sender] = loop.time() - t0

    wall = time.monotonic()
    report: TeamReport = await run_team(team, template, processes=processes, on_state=seen, on_router=started)
    wall = time.monotonic() - wall
    robots = [r for r in report.reports if r.status == "done"]
    out: dict[str, Any] = {
        "n": n,
        "kind": "processes" if processes else "in-process",
        "ok": report.ok,
        "done": len(robots),
        "wall_s": round(wall, 2),
        # from the router listening to the last agent's mission starting (it saw the whole team)
        "join_s": round(max(running.values()), 2) if len(running) == n else None,
    }
    why: dict[str, int] = {}  # the robots that did not finish, by the start of their error
    for r in report.reports:
        if r.status != "done":
            key = re.sub(r"'[^']*'", "'...'", (r.error or r.status).split(":")[0])[:100]  # ids apart
            why[key] = why.get(key, 0) + 1
    if why:
        out["not_done"] = why
    if not robots:
        return out
    per_decision = [r.stats.cpu_s / r.stats.decisions * 1e3 for r in robots if r.stats.decisions]
    out.update(
        received=round(statistics.fmean(r.stats.received for r in robots), 1),
        received_states=round(statistics.fmean(r.stats.received_states for r in robots), 1),
        received_commits=round(statistics.fmean(r.stats.received_commits for r in robots), 1),
        cpu_ms_per_decision=round(statistics.fmean(per_decision), 3) if per_decision else None,
        decide_s=round(statistics.fmean(r.stats.decide_s for r in robots), 4),
        decisions=round(statistics.fmean(r.stats.decisions for r in robots), 1),
        cpu_s=round(statistics.fmean(r.stats.cpu_s for r in robots), 4),
    )
    return out


def _ratios(runs: list[dict[str, Any]]) -> None:
    """Each run's counts over those of N = 10 of its kind (when that ran and is not itself)."""
    base = {r["kind"]: r for r in runs if r["n"] == 10 and "received" in r}
    for r in runs:
        b = base.get(r["kind"])
        if b is None or b is r or "received" not in r:
            continue
        r["over_10"] = {f: round(r[f] / b[f], 2) if r.get(f) and b.get(f) else None for f in FIELDS}


async def run(configs: tuple[tuple[str, int], ...]) -> list[dict[str, Any]]:
    """Every configuration once, in order; their results with the ratios to N = 10."""
    out = []
    with tempfile.TemporaryDirectory(prefix="bite-scale-") as tmp:
        for kind, n in configs:
            print(f"running: squads of 5, N = {n}, {kind}", flush=True)
            out.append(await run_one(Path(tmp), n, processes=kind == "processes"))
    _ratios(out)
    return out


def report(runs: list[dict[str, Any]]) -> str:
    """The table of a run's results."""
    rows = []
    for r in runs:
        ratio = r.get("over_10", {})
        rows.append(
            [
                r["n"],
                r["kind"],
                f"{r['done']}/{r['n']}",
                *(f"{r.get(f, '-')} ({ratio[f]}x)" if ratio.get(f) else r.get(f, "-") for f in FIELDS),
                r["join_s"] if r["join_s"] is not None else "-",
                r["wall_s"],
            ]
        )
    return table(
        "Scale: the squads spec (squads of 5, 3 SF8 votes, S3), per squad member (mean over robots;"
        " in brackets: over N = 10 of the same kind)",
        [
            *("N", "agents", "done", "team msgs received", "states received", "commits received"),
            "CPU ms/decision",
            *("decide s (3 votes)", "join s", "run wall s"),
        ],
        rows,
    )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.scale", description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="N = 5 and 10 in this process only (seconds)")
    parser.add_argument("--big", action="store_true", help="also N = 60 as processes and N = 200 in this process")
    parser.add_argument(
        "--only",
        action="append",
        metavar="KIND:N",
        help="run just this configuration (processes:40, in-process:100; repeatable; N = 10 of a kind gives ratios)",
    )
    parser.add_argument("--out", default="bench-out", help="folder for scale.json (default: bench-out)")
    args = parser.parse_args(argv)
    configure_logging("error")
    configs = QUICK if args.quick else RATIOS + (BIG if args.big else ())
    if args.only:
        try:
            configs = tuple((k, int(n)) for k, _, n in (c.partition(":") for c in args.only))
        except ValueError:
            parser.error("--only takes KIND:N, e.g. processes:40")
        if bad := [k for k, _ in configs if k not in ("processes", "in-process")]:
            parser.error(f"--only: the kind is processes or in-process, not {', '.join(bad)}")
    t0 = time.monotonic()
    try:
        runs = asyncio.run(run(configs))
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    results = {
        "machine": machine(),
        "started": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "seconds": round(time.monotonic() - t0, 1),
        "runs": runs,
    }
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "scale.json").write_text(json.dumps(results, indent=2))
    print()
    print(report(runs))
    for r in runs:
        for why, count in r.get("not_done", {}).items():
            print(f"N = {r['n']} {r['kind']}: {count} robot(s) did not finish: {why}")
    print(f"\n{results['seconds']} s; JSON in {out / 'scale.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
