"""``python -m bench [--quick] [--out DIR]``: run every benchmark, print tables, write JSON.

Ratios are measured side by side in one run so they hold on a noisy machine; nothing here is an
assertion. ``--quick`` runs each benchmark once at small N (the test suite uses it to prove the
benchmarks run).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import sys
import time
from pathlib import Path
from typing import Any

from bite.logs import configure_logging

from . import decisions, footprint, inform, kernel, separate
from .common import machine, table

PY_TREES_SWITCH_US = 17  # the figure for py_trees (not measured here)


def _pl(r: dict[str, Any]) -> str:
    return f"{r['p50_ms']} / {r['p99_ms']}"


def _p50s(r: dict[str, Any], protocols: list[str]) -> list[object]:
    """Each protocol's p50 and p50 / floor ("-" for one a run did not measure)."""
    return [c for p in protocols for c in ((r[p]["p50_ms"], r[p]["over_floor_p50"]) if p in r else ("-", "-"))]


def report(results: dict[str, Any]) -> str:
    out = []
    rows = []
    for r in results["separate"]:
        for proto, fl in separate.PROTOCOLS.items():
            if proto not in r:
                continue  # a run from before this protocol was measured
            b, f = r[proto], r[fl]
            rows.append(
                [
                    r["n"],
                    proto,
                    f"{fl} {_pl(f)}",
                    _pl(b),
                    b["over_floor_p50"],
                    b.get("over_floor_on_loop_p50", "-"),
                    b["over_floor_p99"],
                    f"{b['cpu_ms_per_agent']} / {f['cpu_ms_per_agent']}",
                    b["cpu_over_floor"],
                    f"{b.get('loop_ms_per_agent', '-')} / {f.get('loop_ms_per_agent', '-')}",
                    b["team_rx"],
                    b["state_rx"],
                ]
            )
    out.append(
        table(
            "1. Decisions among separate processes (one per agent, one router process), each against the"
            " floor of its own pattern, interleaved (ms; p50 / p99)",
            [
                *("N", "protocol", "floor", "bite", "p50/floor", "p50/floor on loop", "p99/floor"),
                *("CPU ms/agent bite / floor", "CPU/floor", "of it on the loop", "team rx", "state rx"),
            ],
            rows,
        )
    )
    a2a = [p for p, fl in separate.PROTOCOLS.items() if fl == "a2a" and p != "bus"]  # SF8, SF3, SF6
    call = [p for p, fl in separate.PROTOCOLS.items() if fl == "call"]
    out.append(
        table(
            "1a. The same, p50 only (ms), as the issue's table (SF3 and SF6 beside SF8, on the same floor)",
            [
                *("N", "floor all-to-all", *(c for p in a2a for c in (p, f"{p}/floor")), "floor call"),
                *(c for p in call for c in (p, f"{p}/floor")),
            ],
            [
                [
                    *(r["n"], r["a2a"]["p50_ms"], *_p50s(r, a2a)),
                    *(r["call"]["p50_ms"], *_p50s(r, call)),
                ]
                for r in results["separate"]
            ],
        )
    )
    rows = []
    for r in results["decisions"]["latency"]:
        rows.append(
            [r["n"], _pl(r["a2a"]), _pl(r["call"])]
            + [f"{_pl(r[p])} ({r[p]['over_floor_p50']})" for p in ("SF8", "S1", "S2")]
            + [_pl(r["SF1"]), r["S1"]["team_rx"]]
        )
    out.append(
        table(
            "1b. Decisions with every agent in one process, one event loop (ms; p50 / p99, and p50 / floor)",
            ["N", "floor a2a", "floor call", "SF8", "S1", "S2", "SF1 (no messages)", "S1 team rx"],
            rows,
        )
    )
    out.append(
        table(
            "2. Messages and bytes per decision (sent)",
            ["N", "protocol", "messages", "bytes", "by type"],
            [
                [
                    m["n"],
                    m["protocol"],
                    m["messages"],
                    m["bytes"],
                    ", ".join(f"{k} {v:g}" for k, v in sorted(m["by_type"].items())) or "-",
                ]
                for m in results["decisions"]["messages"]
            ],
        )
    )
    inf = results["inform"]
    out.append(
        table(
            "3. Information sharing on one formation mission (all coordination traffic)",
            ["inform", "informs", "messages", "bytes", "task time (s)"],
            [
                [k, inf[k]["inform_messages"], inf[k]["messages"], inf[k]["bytes"], inf[k]["task_s"]]
                for k in ("focused", "broadcast")
            ],
        )
        + f"\nfocused / broadcast: bytes {inf['bytes_ratio']}, messages {inf['messages_ratio']}"
    )
    k = results["kernel"]
    out.append(
        f"4. Kernel reaction (fact change -> next behavior started), {k['switches']} switches:"
        f" p50 {k['p50_ms']} ms, p99 {k['p99_ms']} ms"
        f" ({round(k['p50_ms'] * 1e3 / PY_TREES_SWITCH_US, 1)}x the ~{PY_TREES_SWITCH_US} us py_trees is said to"
        " spend on a tick that switches behaviours)"
    )
    fp = results["footprint"]
    rows = [
        [
            "1 agent",
            fp["one"]["rss_mb_per_agent"],
            fp["one"]["cpu_pct_per_agent"],
            fp["one"]["rss_mb_total"],
            fp["one"]["cpu_pct_total"],
        ]
    ]
    if "bare" in fp:
        b = fp["bare"]
        rows.append(["a bare zenoh client (floor)", b["rss_mb_per_agent"], b["cpu_pct_per_agent"], "-", "-"])
    if "ten" in fp:
        t = fp["ten"]
        rows.append(["10 agents", t["rss_mb_per_agent"], t["cpu_pct_per_agent"], t["rss_mb_total"], t["cpu_pct_total"]])
    out.append(
        table(
            "5. Footprint of idle agents (separate processes)",
            ["team", "RSS MB/agent", "CPU %/agent", "RSS MB total", "CPU % total"],
            rows,
        )
    )
    out.append(
        "6. Experiment wall-clock: not run here (it takes minutes); measure it with"
        " `bite experiment examples/formation/formation.yaml --runs 5` (docs/experiments.md records one run)"
    )
    return "\n\n".join(out)


async def main_async(quick: bool) -> dict[str, Any]:
    results: dict[str, Any] = {
        "machine": machine(),
        "quick": quick,
        "started": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }
    t0 = time.monotonic()
    print("running: decisions among separate processes", flush=True)
    results["separate"] = await asyncio.to_thread(separate.run, quick)
    print("running: decisions in one process", flush=True)
    results["decisions"] = await decisions.run(quick)
    print("running: kernel reaction", flush=True)
    results["kernel"] = await kernel.run(quick)
    print("running: information sharing", flush=True)
    results["inform"] = await inform.run(quick)
    print("running: footprint", flush=True)
    results["footprint"] = await asyncio.to_thread(footprint.run, quick)
    results["seconds"] = round(time.monotonic() - t0, 1)
    return results


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench", description=__doc__.splitlines()[0] if __doc__ else None)
    parser.add_argument("--quick", action="store_true", help="each benchmark once at small N (seconds, for CI)")
    parser.add_argument("--out", default="bench-out", help="folder for results.json (default: bench-out)")
    args = parser.parse_args(argv)
    configure_logging("error")
    try:
        results = asyncio.run(main_async(args.quick))
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "results.json").write_text(json.dumps(results, indent=2))
    print()
    print(report(results))
    m = results["machine"]
    print(f"\nmachine: {m['cpu']}, {m['cores']} cores; {results['seconds']} s; JSON in {out / 'results.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
