"""Interrupts: switch lag against the bus's one-way delivery, beside the paper's way.

``python -m bench.interrupts [--n 5 --n 20] [--rounds 20] [--out FILE]``

One router (in this process) and N agents, each a separate ``bite-agent`` process on the
kinematic driver. The mission is a chain of ``rounds`` patrols, each a team behavior whose N
children are beats; in each round robot r00 alone sees an emergency (a fact it sets itself) a
moment after the beats started. Two ways of handling it, each its own mission on the same
processes' code:

- ``interrupt``: each patrol has ``interrupts: [{when: seen_k > 0, do: regroup_k, resume:
  next}]`` on a ``merge: local`` fact (only r00 knows). Switch lag of a round: from r00's
  detection to the last member switched (the agents' own ``preemptions``, wall clock). Beside
  it, from the same records, the bus's one-way delivery in the same processes: from r00's
  detection to the alarm reaching the last member's event loop (``heard_at``), so what the
  kernel adds to the delivery (cancelling, leaving the behavior) is their difference.
- ``S3`` (the paper's way, at its best): the designer wired the emergency into every member's
  view: the fact is shared (``merge: max``) and each patrol has ``until: seen_k > 0`` and
  ``terminate: S3``, so Algorithm 2 tells the subteam and the synchronized termination agrees.
  Switch lag: from r00's detection (the fact's value is its wall-clock time) to the last member
  committing S3's termination (the decision records, heard by a tap in this process).

Also zenoh's own floor: one put from one session to N - 1 subscriber sessions through the same
router (in this process, no Python per receiver), from the put to the last arrival.
Everything in one run, so the figures compare; nothing here is an assertion.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import msgspec
import zenoh

from bite.agent.config import read_report
from bite.bus import BusConfig, DecisionRecord, Inform, Router, Tap
from bite.spec import load_team
from bite.team.runner import agent_command, team_config

from .common import summary_ms, table

__all__ = ["floor", "main", "mission"]

TASKS = '''
"""Beats and handlers of the interrupt benchmark."""

import time

from bite import Taskwork


class Beat(Taskwork):
    async def run(self) -> None:
        fact = self.ctx.params.get("spot")
        if fact:  # the one robot that sees the emergency, a moment after the round started
            await self.ctx.clock.sleep(float(self.ctx.params["after"]))
            self.ctx.set_fact(str(fact), time.time())
        while True:
            await self.ctx.clock.sleep(3600)


class Quick(Taskwork):
    async def run(self) -> None:
        pass
'''


def spec(n: int, rounds: int, way: str, after: float) -> str:
    """The mission's YAML: ``rounds`` patrols of ``n`` beats, handled by ``way`` (interrupt | S3)."""
    robots = [f"r{i:02d}" for i in range(n)]
    merge = "local" if way == "interrupt" else "max"
    lines = [
        f"mission: bench-interrupts-{way}-{n}",
        "robots: [" + ", ".join(f"{{id: {r}}}" for r in robots) + "]",
        "facts:",
        *[f"  seen_{k}: {{type: number, merge: {merge}}}" for k in range(rounds)],
        "start: patrol_0",
        "behaviors:",
    ]
    for k in range(rounds):
        beats = [f"beat_{k}_{i}" for i in range(n)]
        lines += [f"  patrol_{k}:", "    team: true", f"    children: [{', '.join(beats)}]"]
        if k + 1 < rounds:
            lines.append(f"    next: [patrol_{k + 1}]")
        if way == "interrupt":
            lines.append(f'    interrupts: [{{when: "seen_{k} > 0", do: regroup_{k}, resume: next}}]')
            lines.append(f'  regroup_{k}: {{team: true, taskwork: "bench_tasks:Quick"}}')
        else:
            lines += [f'    until: "seen_{k} > 0"', "    terminate: S3"]
        for i, b in enumerate(beats):
            extra = f", params: {{spot: seen_{k}, after: {after}}}" if i == 0 else ""
            lines.append(f'  {b}: {{taskwork: "bench_tasks:Beat"{extra}}}')
    lines.append("settings: {mission_timeout: 300, join_timeout: 120}")
    return "\n".join(lines) + "\n"


async def mission(n: int, rounds: int, way: str, after: float = 0.3) -> tuple[list[float], list[float]]:
    """Switch lag (s) of each round of one mission, and (interrupts only) the alarm's delivery to
    the last member's loop, as described in the module's docstring."""
    with tempfile.TemporaryDirectory(prefix="bite-bench-int-") as tmp:
        folder = Path(tmp)
        (folder / "bench_tasks.py").write_text(TASKS)
        (folder / "spec.yaml").write_text(spec(n, rounds, way, after))
        team = load_team(folder / "spec.yaml")
        template = team_config(team, driver={"kind": "kinematic"}, state_rate=2.0)
        env = {**os.environ, "PYTHONUNBUFFERED": "1"}
        commits: dict[str, dict[str, float]] = {}  # S3: patrol -> robot -> when it committed the termination
        seen: dict[str, float] = {}  # S3: patrol -> r00's wall clock when it saw the emergency (the fact's value)
        async with Router() as router, Tap(team.spec.mission, BusConfig(connect=router.endpoints)) as tap:

            async def listen() -> None:
                async for ev in tap.events():
                    m = ev.message
                    if isinstance(m, DecisionRecord) and m.kind == "terminate":
                        commits.setdefault(m.point, {})[m.sender] = m.started + m.ms / 1000
                    elif isinstance(m, Inform):
                        for name, value in m.facts.items():
                            if name.startswith("seen_") and isinstance(value, float):
                                seen.setdefault(f"patrol_{name[5:]}", value)

            procs = []
            async with asyncio.TaskGroup() as tg:
                listener = tg.create_task(listen())
                for r in team.robots:
                    bus = msgspec.structs.replace(template.bus, connect=router.endpoints)
                    cfg = msgspec.structs.replace(template, robot=r, bus=bus)
                    cmd = [*agent_command(cfg, folder / f"{r}.json"), "--log-level", "warning"]
                    procs.append(
                        await asyncio.create_subprocess_exec(
                            *cmd, env=env, stdout=asyncio.subprocess.DEVNULL, stderr=asyncio.subprocess.DEVNULL
                        )
                    )
                try:
                    async with asyncio.timeout(600):
                        codes = [await p.wait() for p in procs]
                finally:
                    for p in procs:
                        if p.returncode is None:
                            p.kill()
                            await p.wait()
                    listener.cancel()
        reports = [read_report(folder / f"{r}.json", r, c) for r, c in zip(team.robots, codes, strict=True)]
    bad = [f"{r.robot}: {r.error}" for r in reports if r.status != "done"]
    if bad:
        raise RuntimeError(f"{way} N={n}: " + "; ".join(bad))
    if way == "interrupt":
        rounds_seen: dict[float, list[tuple[float, float]]] = {}
        for rep in reports:
            for p in rep.stats.preemptions:
                rounds_seen.setdefault(p.detected_at, []).append((p.switched_at, p.heard_at))
        whole = [(d, s) for d, s in sorted(rounds_seen.items()) if len(s) == n]
        return [max(x for x, _ in s) - d for d, s in whole], [max(h for _, h in s) - d for d, s in whole]
    # S3: from r00's detection (the value r00 informed the team of) to the last member's commit
    return [max(commits[p].values()) - t for p, t in sorted(seen.items()) if len(commits.get(p, {})) == n], []


def floor(endpoints: tuple[str, ...], n: int, iterations: int) -> list[float]:
    """One-way delivery (s) of one put to n - 1 subscriber sessions through the router, per iteration."""
    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("connect/endpoints", json.dumps(list(endpoints)))
    conf.insert_json5("scouting/multicast/enabled", "false")
    pub_s = zenoh.open(conf)
    subs_s = [zenoh.open(conf) for _ in range(n - 1)]
    lock = threading.Lock()
    got = {"n": 0, "t": 0.0}
    done = threading.Event()

    def heard(_: zenoh.Sample) -> None:
        with lock:
            got["n"] += 1
            if got["n"] == n - 1:
                got["t"] = time.perf_counter()
                done.set()

    subs = [s.declare_subscriber("bite/bench-floor/alarm", heard) for s in subs_s]
    try:
        time.sleep(0.5)  # let every declaration reach the router (setup only, never timed)
        out = []
        for _ in range(iterations + 5):
            with lock:
                got.update(n=0, t=0.0)
            done.clear()
            t0 = time.perf_counter()
            pub_s.put("bite/bench-floor/alarm", b"x" * 120, express=True, priority=zenoh.Priority.DATA_HIGH)
            if not done.wait(5.0):
                raise RuntimeError("the floor's put did not reach every subscriber in 5 s")
            out.append(got["t"] - t0)
            time.sleep(0.01)
        return out[5:]
    finally:
        for s in subs:
            s.undeclare()
        for s in [pub_s, *subs_s]:
            s.close()


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(prog="python -m bench.interrupts", description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, action="append", help="team sizes (default 5 and 20)")
    ap.add_argument("--rounds", type=int, default=20, help="emergencies per mission (default 20)")
    ap.add_argument("--out", help="write the figures as JSON here")
    args = ap.parse_args(argv)
    rows = []
    results: list[dict[str, Any]] = []
    for n in args.n or [5, 20]:

        async def one(n: int = n) -> dict[str, Any]:
            async with Router() as router:
                fl = await asyncio.to_thread(floor, router.endpoints, n, 200)
            lags, delivery = await mission(n, args.rounds, "interrupt")
            s3, _ = await mission(n, args.rounds, "S3")
            over = [a - b for a, b in zip(lags, delivery, strict=True)]
            return {
                "n": n,
                "zenoh_floor": summary_ms(fl),
                "delivery": summary_ms(delivery),
                "interrupt": summary_ms(lags),
                "interrupt_over_delivery": summary_ms(over),
                "S3": summary_ms(s3),
                "load_avg_1m": os.getloadavg()[0],
            }

        r = asyncio.run(one())
        results.append(r)
        z, d, i, o, s3 = r["zenoh_floor"], r["delivery"], r["interrupt"], r["interrupt_over_delivery"], r["S3"]
        rows.append(
            [
                n,
                f"{z['p50_ms']} / {z['p99_ms']}",
                f"{d['p50_ms']} / {d['p99_ms']}",
                f"{i['p50_ms']} / {i['p99_ms']}",
                f"{o['p50_ms']} / {o['p99_ms']}",
                f"{s3['p50_ms']} / {s3['p99_ms']}",
                f"{i['n']} / {s3['n']}",
                f"{r['load_avg_1m']:.1f}",
            ]
        )
    print(
        table(
            "Switch lag, first detection to the last member switched (ms, p50 / p99), one process per robot",
            ["N", "zenoh put", "alarm to last loop", "interrupt", "interrupt - delivery", "S3", "rounds", "load"],
            rows,
        )
    )
    if args.out:
        Path(args.out).write_text(json.dumps(results, indent=2))


if __name__ == "__main__":
    sys.exit(main())
