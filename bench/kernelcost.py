"""The kernel's own CPU per decision: ``python -m bench.kernelcost [--protocol P] [--profile]``.

Five ``Control`` runs (one per robot) on one event loop, talking through in-memory channels
(:mod:`bench.memnet`: no zenoh, no telemetry, no observer), each reaching one point bound to the
protocol (:func:`bench.decisions.point_graph`) and running its graph of steps, again and again.
Reported per agent per decision: the process's CPU time (``time.process_time``, after warm-up
runs; the least of five equal parts of the run, as other work on the machine only adds) and the
Python function calls (counted by ``cProfile`` over a second, shorter pass).
``--profile`` prints that pass's heaviest functions by their own time.
"""

from __future__ import annotations

import argparse
import asyncio
import cProfile
import io
import pstats
import time
from typing import Any

from bite.interactions import Library
from bite.kernel import Control, TeamHierarchy
from bite.logs import configure_logging

from .decisions import Instant, point_graph
from .memnet import MemoryNet

__all__ = ["PROTOCOLS", "measure", "run"]

PROTOCOLS = ("SF8", "SF3", "S1", "S2", "SF1")
N = 5
WARM = 50


async def _decisions(
    protocol: str, n: int, iterations: int, profile: cProfile.Profile | None = None, chunks: int = 1
) -> list[float]:
    """CPU seconds per agent per decision of ``n`` robots, for each of ``chunks`` runs of
    ``iterations`` decisions."""
    robots = [f"r{i}" for i in range(n)]
    net = MemoryNet(robots)
    lib = Library()
    graph = point_graph(protocol)
    controls = [
        Control(
            graph,
            TeamHierarchy(robots),
            r,
            resolve=lib,
            atomic=Instant,
            channels=net.factory(r),
            alive=net.alive,
        )
        for r in robots
    ]
    for _ in range(WARM):
        await asyncio.gather(*(c.run() for c in controls))
    out = []
    for _ in range(chunks):
        if profile is not None:
            profile.enable()
        t0 = time.process_time()
        for _ in range(iterations):
            await asyncio.gather(*(c.run() for c in controls))
        dt = time.process_time() - t0
        if profile is not None:
            profile.disable()
        out.append(dt / iterations / n)
    return out


def measure(protocol: str, iterations: int = 2000, n: int = N, top: int = 0) -> dict[str, Any]:
    """CPU (us) and function calls per agent per decision for ``protocol``; ``top`` > 0 adds the
    profile's ``top`` heaviest functions (text)."""
    chunks = 5 if iterations >= 50 else 1
    cpu = min(asyncio.run(_decisions(protocol, n, iterations // chunks, chunks=chunks)))
    prof = cProfile.Profile()
    passes = max(1, iterations // 2)
    asyncio.run(_decisions(protocol, n, passes, prof))
    stats = pstats.Stats(prof)
    calls = sum(v[1] for v in stats.stats.values())  # type: ignore[attr-defined]
    out: dict[str, Any] = {
        "protocol": protocol,
        "n": n,
        "iterations": iterations,
        "cpu_us_per_agent": round(cpu * 1e6, 1),
        "calls_per_agent": round(calls / passes / n, 1),
    }
    if top:
        text = io.StringIO()
        pstats.Stats(prof, stream=text).sort_stats("tottime").print_stats(top)
        out["profile"] = text.getvalue()
    return out


def run(quick: bool = False) -> list[dict[str, Any]]:
    """Every protocol of :data:`PROTOCOLS`, once each (``quick``: a few decisions only)."""
    return [measure(p, 20 if quick else 2000) for p in PROTOCOLS]


def main() -> None:
    """Print CPU and calls per agent per decision, one line per protocol."""
    parser = argparse.ArgumentParser(prog="python -m bench.kernelcost", description=__doc__)
    parser.add_argument("--protocol", choices=PROTOCOLS, action="append", help="only this one (repeatable)")
    parser.add_argument("--iterations", type=int, default=2000)
    parser.add_argument("--profile", type=int, default=0, metavar="TOP", help="print the TOP heaviest functions")
    args = parser.parse_args()
    configure_logging("error")
    print(f"{'protocol':<9}{'CPU us/agent/decision':>23}{'calls/agent/decision':>22}")
    for p in args.protocol or PROTOCOLS:
        r = measure(p, args.iterations, top=args.profile)
        print(f"{p:<9}{r['cpu_us_per_agent']:>23}{r['calls_per_agent']:>22}")
        if "profile" in r:
            print(r["profile"])


if __name__ == "__main__":
    main()
