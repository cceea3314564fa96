"""Benchmark 1 (headline): decisions among agents that are separate processes, against their floors.

One ``bite router`` process; N :mod:`bench.agentproc` processes, each its own zenoh client of it,
each with a real agent's state traffic on. This process is the controller: it says "go" for one
slot (one iteration of one pattern) and waits until every agent has answered, so slots never
overlap. Each iteration runs every pattern once, in a shuffled order (a seeded generator), so a
protocol and its floor are measured interleaved, in the same processes, under the same load:

- ``null``: nothing but the go and the answer, the harness's own cost (subtracted from CPU);
- ``a2a`` and ``call``: the floors (:mod:`bench.floor`); SF8, SF3 and SF6 are divided by
  ``a2a``, S1 and S2 by ``call``, the pattern each protocol has;
- ``bus``: SF8's round through bite's bus alone (a channel, a round collected on zenoh's side, no
  kernel), divided by ``a2a`` too: SF8 / bus is what the kernel and the interaction add;
- ``SF8``, ``SF3``, ``SF6``, ``S1``, ``S2``: the protocol through the kernel, as in a real agent
  (SF3 and SF6 allocate three children by the head angles or colors every member sends to all).

Per slot: latency from the first member starting to the last member finishing; CPU of each agent
process (every thread, zenoh's included) from this slot's start to the next's, minus the mean of
the ``null`` slots, and the part of it spent on the event loop's thread; state messages received
by all agents in the same window. A floor's members are done on zenoh's callback threads; when
that done reached each member's event loop is timed too, and each protocol's p50 is also given
over that "floor on the loop", which splits the gap into the hand-off any asyncio program on
zenoh pays and the rest. Team messages
received (decoded) by all agents per decision come from the bus's counts by message type, so a
message that arrives before its receiver's slot starts is still charged to its own protocol.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import signal
import statistics
import subprocess
import sys
import threading
import time
from collections import defaultdict
from pathlib import Path
from typing import Any

import zenoh

from bite.bus import free_port

from .agentproc import ROOT
from .common import summary_ms, table
from .phases import PHASES

__all__ = ["PROTOCOLS", "main", "run", "run_team"]

# protocol -> the floor of its own pattern: SF8 (a vote), SF3 and SF6 (allocations by an exchanged
# value) are one all-to-all round; S1 and S2 are a call, answers to the caller, an announcement;
# "bus" is SF8's round through bite's bus alone (no kernel), which splits SF8's cost in two
PROTOCOLS = {"bus": "a2a", "SF8": "a2a", "SF3": "a2a", "SF6": "a2a", "S1": "call", "S2": "call"}
HERE = Path(__file__).resolve().parent.parent


def _zcfg(endpoint: str) -> zenoh.Config:
    c = zenoh.Config()
    c.insert_json5("mode", '"client"')
    c.insert_json5("connect/endpoints", json.dumps([endpoint]))
    c.insert_json5("scouting/multicast/enabled", "false")
    return c


class _Controller:
    """Says go, collects every agent's answer (callbacks on zenoh threads)."""

    def __init__(self, session: zenoh.Session, team: list[str]) -> None:
        self.s = session
        self.team = team
        self.cond = threading.Condition()
        self.ready: set[str] = set()
        self.done: dict[int, dict[str, Any]] = defaultdict(dict)
        self.subs = [
            session.declare_subscriber(f"{ROOT}/ctl/ready/*", self._on_ready),
            session.declare_subscriber(f"{ROOT}/ctl/done/*", self._on_done),
        ]

    def _on_ready(self, sample: zenoh.Sample) -> None:
        with self.cond:
            self.ready.add(str(sample.key_expr).rsplit("/", 1)[1])
            self.cond.notify_all()

    def _on_done(self, sample: zenoh.Sample) -> None:
        robot = str(sample.key_expr).rsplit("/", 1)[1]
        report = json.loads(sample.payload.to_bytes())
        with self.cond:
            self.done[report["j"]][robot] = report
            self.cond.notify_all()

    def wait_ready(self, within: float, procs: list[subprocess.Popen[bytes]]) -> None:
        deadline = time.monotonic() + within
        with self.cond:
            while len(self.ready) < len(self.team):
                if time.monotonic() > deadline or any(p.poll() is not None for p in procs):
                    raise RuntimeError(f"agents not ready: {sorted(set(self.team) - self.ready)}")
                self.cond.wait(0.5)

    def slot(self, j: int, pattern: str, k: int, warm: int = 0) -> dict[str, Any]:
        """Run slot ``j`` (iteration ``k`` of ``pattern``; the first ``warm`` iterations are not
        measured, and the last of them is where agents timing phases count calls)."""
        go = {"j": j, "p": pattern, "k": k, "m": k >= warm, "c": k == warm - 1}
        self.s.put(f"{ROOT}/ctl/go", json.dumps(go).encode())
        deadline = time.monotonic() + 30
        with self.cond:
            while len(self.done[j]) < len(self.team):
                if time.monotonic() > deadline:
                    raise RuntimeError(f"slot {j} ({pattern}) incomplete: {sorted(self.done[j])}")
                self.cond.wait(1.0)
            return self.done[j]

    def close(self) -> None:
        for sub in self.subs:
            sub.undeclare()


def run_team(
    n: int, iterations: int, warm: int = 5, seed: int = 11, only: list[str] | None = None, phases: bool = False
) -> dict[str, Any]:
    """One team of ``n`` agent processes: every pattern (or ``only`` these, and ``null``)
    ``iterations`` times (after ``warm``); ``phases``: where each slot's loop time goes too
    (:mod:`bench.phases`; the wrapping costs a little, so not for the headline figures)."""
    team = [f"r{i:02d}" for i in range(n)]
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    env = {**os.environ, "PYTHONPATH": str(HERE) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    env.pop("BENCH_PHASES", None)
    if phases:
        env["BENCH_PHASES"] = "1"
    router = subprocess.Popen(
        [sys.executable, "-m", "bite_cli.main", "router", "--listen", endpoint], stdout=subprocess.PIPE, env=env
    )
    procs: list[subprocess.Popen[bytes]] = []
    session = None
    ctl = None
    try:
        assert router.stdout is not None
        router.stdout.readline()
        session = zenoh.open(_zcfg(endpoint))
        ctl = _Controller(session, team)
        for r in team:
            cmd = [sys.executable, "-m", "bench.agentproc", "--robot", r, "--team", ",".join(team)]
            cmd += ["--connect", endpoint]
            procs.append(subprocess.Popen(cmd, cwd=HERE, env=env))
        ctl.wait_ready(60 + 6 * n, procs)
        patterns = ["null", *(only or [*sorted(set(PROTOCOLS.values())), *PROTOCOLS])]
        rng = random.Random(seed)
        slots: list[tuple[int, str]] = []  # (k, pattern) of slot j
        reports = []
        for k in range(warm + iterations):
            order = patterns[:]
            rng.shuffle(order)
            for p in order:
                reports.append(ctl.slot(len(slots), p, k, warm))
                slots.append((k, p))
        reports.append(ctl.slot(len(slots), "null", -1))  # closes the last slot's counters
        session.put(f"{ROOT}/ctl/go", json.dumps({"j": -1, "p": "stop", "k": -1}).encode())
        for p in procs:
            p.wait(20)
    finally:
        if ctl is not None:
            ctl.close()
        if session is not None:
            session.close()
        for p in procs:
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        for p in [*procs, router]:
            if p is router:
                p.send_signal(signal.SIGINT)
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(10)
        if router.stdout is not None:
            router.stdout.close()
    return _summarize(n, team, slots, reports, warm, warm + iterations)


def _summarize(
    n: int,
    team: list[str],
    slots: list[tuple[int, str]],
    reports: list[dict[str, Any]],
    warm: int,
    runs: int,
) -> dict[str, Any]:
    lat: dict[str, list[float]] = defaultdict(list)
    on_loop: dict[str, list[float]] = defaultdict(list)  # a floor's latency to its done reaching each loop
    cpu: dict[str, list[float]] = defaultdict(list)  # per slot: mean over agents, seconds
    team_rx: dict[str, list[float]] = defaultdict(list)
    loop: dict[str, list[float]] = defaultdict(list)  # the same, of the loop's thread only
    state_rx: dict[str, list[float]] = defaultdict(list)
    for j, (k, p) in enumerate(slots):
        if k < warm:
            continue
        now, nxt = reports[j], reports[j + 1]
        lat[p].append(max(now[r]["t1"] for r in team) - min(now[r]["t0"] for r in team))
        if "t1_loop" in now[team[0]]:
            on_loop[p].append(max(now[r]["t1_loop"] for r in team) - min(now[r]["t0"] for r in team))
        cpu[p].append(statistics.fmean(nxt[r]["cpu"] - now[r]["cpu"] for r in team))
        loop[p].append(statistics.fmean(nxt[r]["loop"] - now[r]["loop"] for r in team))
        team_rx[p].append(sum(nxt[r]["team"] - now[r]["team"] for r in team))
        state_rx[p].append(sum(nxt[r]["state"] - now[r]["state"] for r in team))
    base, loop_base = statistics.fmean(cpu["null"]), statistics.fmean(loop["null"])
    out: dict[str, Any] = {"n": n, "iterations": len(lat["null"]), "null_cpu_ms": round(base * 1e3, 3)}
    for p in lat:
        if p == "null":
            continue
        out[p] = {
            **summary_ms(lat[p]),
            "cpu_ms_per_agent": round(max(0.0, statistics.fmean(cpu[p]) - base) * 1e3, 3),
            "loop_ms_per_agent": round(max(0.0, statistics.fmean(loop[p]) - loop_base) * 1e3, 3),
            "team_rx": round(statistics.fmean(team_rx[p]), 1),
            "state_rx": round(statistics.fmean(state_rx[p]), 1),
        }
        if on_loop[p]:
            out[p]["p50_on_loop_ms"] = summary_ms(on_loop[p])["p50_ms"]
    rx: dict[str, int] = defaultdict(int)  # every run's receptions (warm-ups too), by protocol
    for r in team:
        for tag, count in reports[-1][r]["rx_by_tag"].items():
            rx[tag.split(".")[0]] += count  # "sf8.vote" counts for sf8; a floor's pattern for itself
    for proto, fl in PROTOCOLS.items():
        if proto not in out or fl not in out:
            continue
        f, b = out[fl], out[proto]
        b["team_rx"] = round(rx[proto.lower()] / runs, 1)
        f["team_rx"] = round(rx[fl] / runs, 1)
        b["over_floor_p50"] = round(b["p50_ms"] / f["p50_ms"], 2)
        b["over_floor_p99"] = round(b["p99_ms"] / f["p99_ms"], 2)
        if "p50_on_loop_ms" in f:  # the same floor, done when its result reached the event loop
            b["over_floor_on_loop_p50"] = round(b["p50_ms"] / f["p50_on_loop_ms"], 2)
        b["cpu_over_floor"] = round(b["cpu_ms_per_agent"] / f["cpu_ms_per_agent"], 2) if f["cpu_ms_per_agent"] else None
    if "phases" in reports[-1][team[0]]:  # the mean over agents, per pattern and phase
        per = [reports[-1][r]["phases"] for r in team]
        out["phases"] = {p: {ph: round(statistics.fmean(a[p][ph] for a in per), 1) for ph in per[0][p]} for p in per[0]}
    return out


def run(quick: bool) -> list[dict[str, Any]]:
    """Every team size of the headline benchmark."""
    plan = [(3, 10)] if quick else [(3, 300), (5, 300), (10, 200), (20, 100)]
    out = []
    for n, iterations in plan:
        out.append(run_team(n, iterations, warm=2 if quick else 5))
        print(f"  separate processes: N={n} done", flush=True)
    return out


def main(argv: list[str] | None = None) -> None:
    """``python -m bench.separate [--n N] [--iterations K]``: one team size, printed per pattern."""
    summary = __doc__.splitlines()[0] if __doc__ else None
    p = argparse.ArgumentParser(prog="python -m bench.separate", description=summary)
    p.add_argument("--n", type=int, default=5, help="agents (processes), default 5")
    p.add_argument("--iterations", type=int, default=100, help="iterations of every pattern, default 100")
    p.add_argument("--seed", type=int, default=11, help="of the shuffled slot order")
    p.add_argument("--only", help="these patterns only, comma separated (e.g. a2a,SF8); default all")
    p.add_argument(
        "--phases",
        action="store_true",
        help="also print where each slot's loop-thread CPU goes, per pattern (bench/phases.py)",
    )
    args = p.parse_args(argv)
    only = args.only.split(",") if args.only else None
    unknown = sorted(set(only or ()) - {*PROTOCOLS, *PROTOCOLS.values()})
    if unknown:
        p.error(f"unknown patterns {unknown}; known: {', '.join([*sorted(set(PROTOCOLS.values())), *PROTOCOLS])}")
    r = run_team(args.n, args.iterations, seed=args.seed, only=only, phases=args.phases)
    rows = []
    for name in ("a2a", "call", *PROTOCOLS):
        if name not in r or (name in PROTOCOLS and "over_floor_p50" not in r[name]):
            continue  # not run (--only), or run without its floor
        v = r[name]
        ratios = (
            (v["over_floor_p50"], v.get("over_floor_on_loop_p50", "-"), v["over_floor_p99"], v["cpu_over_floor"])
            if name in PROTOCOLS
            else ("", f"({v['p50_on_loop_ms']} ms)" if "p50_on_loop_ms" in v else "", "", "")
        )
        fl = PROTOCOLS.get(name, "-")
        rows.append(
            [name, fl, v["p50_ms"], v["p99_ms"], v["cpu_ms_per_agent"], v["loop_ms_per_agent"], *ratios, v["team_rx"]]
        )
    head = [
        "pattern",
        "floor",
        "p50 ms",
        "p99 ms",
        "CPU ms/agent",
        "loop ms",
        "p50/floor",
        "p50/floor@loop",
        "p99/floor",
        "CPU/floor",
        "team rx",
    ]
    print(table(f"N={args.n}, {r['iterations']} iterations, interleaved", head, rows))
    if "phases" in r:
        cols = [*PHASES, "rest", "slot", "calls"]
        prows = [[name, *(r["phases"][name][c] for c in cols)] for name in r["phases"]]
        title = "loop-thread CPU per slot and agent, us (calls: Python calls in one slot; rest: outside every phase)"
        print(table(title, ["pattern", *cols], sorted(prows)))


if __name__ == "__main__":
    main()
