"""Benchmarks 1 and 2: decision latency against the transport's floor; messages per decision.

Every agent has its own Zenoh session, a client of one router on loopback, all in this process.
The *floor* is the bare message pattern of one vote written directly on zenoh: the caller puts a
call, every other member answers from its zenoh callback, the caller puts the result; latency runs
from the call to the moment the last member has the result. The bite figure runs the same
decision through the kernel (Control -> interaction graph -> Bus -> asyncio), from the start of
the point to the last member committing.
"""

from __future__ import annotations

import asyncio
import json
import threading
import time
from collections import defaultdict
from typing import Any

import zenoh

from bite.bus import Bus, BusConfig, Router
from bite.interactions import Library, load
from bite.kernel import Behavior, BehaviorGraph, Control, Observer, Point, TeamHierarchy

from .common import summary_ms


def _zcfg(endpoints: tuple[str, ...]) -> zenoh.Config:
    c = zenoh.Config()
    c.insert_json5("mode", '"client"')
    c.insert_json5("connect/endpoints", json.dumps(list(endpoints)))
    c.insert_json5("scouting/multicast/enabled", "false")
    return c


def floor(endpoints: tuple[str, ...], n: int, iterations: int) -> list[float]:
    """Latency of one raw-zenoh vote (call, n-1 ballots, result), in seconds, per iteration."""
    sessions = [zenoh.open(_zcfg(endpoints)) for _ in range(n)]
    lock = threading.Lock()
    state: dict[str, Any] = {}
    done = threading.Event()
    entities = []
    try:
        caller = sessions[0]

        def on_ballot(sample: zenoh.Sample) -> None:
            with lock:
                state["ballots"] += 1
                last = state["ballots"] == n - 1
            if last:
                caller.put("floor/result", b"x", congestion_control=zenoh.CongestionControl.BLOCK)

        entities.append(caller.declare_subscriber("floor/ballot/*", on_ballot))
        for i, s in enumerate(sessions):
            if i:

                def on_call(sample: zenoh.Sample, s: zenoh.Session = s, i: int = i) -> None:
                    s.put(f"floor/ballot/{i}", b"b", congestion_control=zenoh.CongestionControl.BLOCK)

                entities.append(s.declare_subscriber("floor/call", on_call))

            def on_result(sample: zenoh.Sample) -> None:
                with lock:
                    state["results"] += 1
                    if state["results"] == n:
                        state["end"] = time.perf_counter()
                        done.set()

            entities.append(s.declare_subscriber("floor/result", on_result))
        time.sleep(0.5)  # let every declaration reach the router (setup only, never timed)
        out = []
        for _ in range(iterations + 5):
            with lock:
                state.update(ballots=0, results=0, end=0.0)
            done.clear()
            t0 = time.perf_counter()
            if n == 1:
                caller.put("floor/result", b"x")
            else:
                caller.put("floor/call", b"c", congestion_control=zenoh.CongestionControl.BLOCK)
            if not done.wait(5):
                raise RuntimeError(f"floor vote with {n} members did not complete")
            out.append(state["end"] - t0)
            time.sleep(0.002)
        return out[5:]  # the first few warm the routes up
    finally:
        for e in entities:
            e.undeclare()
        for s in sessions:
            s.close()


class _Ends(Observer):
    def __init__(self) -> None:
        self.ends: dict[str, float] = {}

    def interaction_ended(self, control, ctx, seconds, outcome) -> None:  # type: ignore[no-untyped-def]
        if control.depth == 0:
            self.ends[control.me] = asyncio.get_running_loop().time()


class Instant:
    """An atomic behavior that ends at once (the decisions are what is measured)."""

    def __init__(self, frame: object) -> None:
        pass

    async def run(self) -> None:
        return None

    async def stop(self) -> None:
        return None


def point_graph(protocol: str) -> BehaviorGraph:
    """The smallest graph with one point of the kind ``protocol`` serves, bound to it."""
    kind = load(protocol).kind
    point = {kind: Point(kind, protocol)}
    if kind == "decide":
        root, leaves = Behavior("s", team=True, next=("x", "y"), points=point), ("x", "y")
    elif kind == "allocate":
        root, leaves = Behavior("s", team=True, children=("l", "f", "g"), points=point), ("l", "f", "g")
    else:
        root, leaves = Behavior("s", team=True, children=("w",), points=point), ("w",)
    return BehaviorGraph([root, *map(Behavior, leaves)], "s")


def _message_row(n: int, protocol: str, per: dict[str, float], nbytes: float, **more: Any) -> dict[str, Any]:
    return {
        "n": n,
        "protocol": protocol,
        "messages": round(sum(per.values()), 2),
        "bytes": round(nbytes),
        "by_type": per,
        **more,
    }


async def through_bite(
    endpoints: tuple[str, ...], n: int, protocol: str, iterations: int
) -> tuple[list[float], dict[str, float], float]:
    """Latencies (s) of ``protocol`` among n agents, messages per decision by type, bytes per decision."""
    robots = [f"r{i:02d}" for i in range(n)]
    buses = [Bus("bench", r, BusConfig(connect=endpoints)) for r in robots]
    await asyncio.gather(*(b.start() for b in buses))
    try:
        for b in buses:
            missing = await b.membership.wait_for(robots, 20)
            if missing:
                raise RuntimeError(f"{len(missing)} agents never came alive")
        lib = Library()
        graph = point_graph(protocol)
        loop = asyncio.get_running_loop()
        lat = []
        before = [dict(b.counters.by_tag) for b in buses]
        bytes_before = sum(b.counters.sent_bytes for b in buses)
        warm = 3
        for k in range(iterations + warm):
            obs = _Ends()
            controls = [
                Control(
                    graph,
                    TeamHierarchy(robots),
                    r,
                    resolve=lib,
                    atomic=Instant,
                    channels=b,
                    observer=obs,
                    alive=b.alive,
                    instance_prefix=f"k{k}.",
                )
                for r, b in zip(robots, buses, strict=True)
            ]
            t0 = loop.time()
            async with asyncio.timeout(30):
                await asyncio.gather(*(c.run() for c in controls))
            if k >= warm:
                lat.append(max(obs.ends.values()) - t0)
            if k == warm - 1:
                before = [dict(b.counters.by_tag) for b in buses]
                bytes_before = sum(b.counters.sent_bytes for b in buses)
        per: dict[str, float] = defaultdict(float)
        for b, was in zip(buses, before, strict=True):
            for tag, count in b.counters.by_tag.items():
                per[tag] += (count - was.get(tag, 0)) / iterations
        sent_bytes = (sum(b.counters.sent_bytes for b in buses) - bytes_before) / iterations
        return lat, dict(per), sent_bytes
    finally:
        await asyncio.gather(*(b.close() for b in buses))


async def run(quick: bool) -> dict[str, Any]:
    """Benchmarks 1 and 2."""
    sizes = [3] if quick else [3, 5, 10, 25, 50]
    iters = {3: 200, 5: 200, 10: 100, 25: 40, 50: 20}
    out: dict[str, Any] = {"latency": [], "messages": [], "allocation": []}
    async with Router() as router:
        ep = router.endpoints
        for n in sizes:
            it = 10 if quick else iters[n]
            fl = await asyncio.to_thread(floor, ep, n, it)
            row: dict[str, Any] = {"n": n, "floor": summary_ms(fl)}
            for proto in ("SF8", "S1", "SF1"):
                lat, per, nbytes = await through_bite(ep, n, proto, it)
                row[proto] = summary_ms(lat)
                if n <= 10:
                    out["messages"].append(_message_row(n, proto, per, nbytes))
            for proto in ("SF8", "S1"):
                row[f"{proto}_over_floor_p50"] = round(row[proto]["p50_ms"] / row["floor"]["p50_ms"], 2)
            out["latency"].append(row)
            print(f"  decisions: N={n} done", flush=True)
        lat, per, _ = await through_bite(ep, 3, "S2", 20 if quick else 200)
        out["allocation"].append({**summary_ms(lat), "samples": len(lat), "n": 3, "protocol": "S2", "roles": 3})
        extra = ["SF4", "SF5", "SF7", "SF9", "SF2", "SF3", "SF6", "S2", "S3"]
        for n in [3] if quick else [3, 5, 10]:
            for proto in extra:
                lat, per, nbytes = await through_bite(ep, n, proto, 10 if quick else 30)
                out["messages"].append(_message_row(n, proto, per, nbytes, latency=summary_ms(lat)))
    return out
