"""Benchmarks 1b and 2: decisions with every agent in this one process; messages per decision.

The agents share one Zenoh client session of one router on loopback (``share_session``, as the
in-process team of ``bite run`` does: :mod:`bite.bus.hub`), so their messages to each other are
handed over in Python; all run on this process's one event loop, each with its telemetry
publishing its state as a real agent does (and every bus subscribed to the states). The *floors*
are the protocols' message patterns written directly on zenoh (:mod:`bench.floor`: ``a2a`` for
SF8, ``call`` for S1 and S2) by N sessions of this process, one per member (not one shared
session), with each member answering from zenoh's callback thread, from the first member starting
to the last one done. The bite
figure runs the decision through the kernel (Control -> interaction graph -> Bus -> asyncio),
from the start of the point to the last member committing. The separate-process benchmark
(:mod:`bench.separate`) is the headline; this one shows what one shared loop adds, up to N = 50.
"""

from __future__ import annotations

import asyncio
import json
import threading
import time
from collections import defaultdict
from typing import Any

import zenoh

from bite.agent.assembly import freeze_startup
from bite.agent.telemetry import Telemetry
from bite.bus import Bus, BusConfig, Router
from bite.interactions import Library, load
from bite.kernel import (
    Behavior,
    BehaviorGraph,
    Control,
    Frame,
    GraphRun,
    InteractionContext,
    Observer,
    Point,
    TeamHierarchy,
)
from bite.robots import KinematicWorld

from .common import summary_ms
from .floor import Floor


def _zcfg(endpoints: tuple[str, ...]) -> zenoh.Config:
    c = zenoh.Config()
    c.insert_json5("mode", '"client"')
    c.insert_json5("connect/endpoints", json.dumps(list(endpoints)))
    c.insert_json5("scouting/multicast/enabled", "false")
    return c


def floor(endpoints: tuple[str, ...], n: int, iterations: int, pattern: str = "call") -> list[float]:
    """Latency (s) of ``pattern`` (:mod:`bench.floor`) on raw zenoh among n sessions of this process,
    from the first member starting to the last one done, per iteration."""
    robots = [f"r{i:02d}" for i in range(n)]
    sessions = [zenoh.open(_zcfg(endpoints)) for _ in range(n)]
    lock = threading.Lock()
    state = {"done": 0, "end": 0.0}
    done = threading.Event()

    def on_done(p: str, k: int, t: float) -> None:
        with lock:
            state["done"] += 1
            if state["done"] == n:
                state["end"] = t
                done.set()

    floors = [
        Floor(s, "bite/bench-inproc", r, robots, robots[0], on_done) for s, r in zip(sessions, robots, strict=True)
    ]
    try:
        time.sleep(0.5)  # let every declaration reach the router (setup only, never timed)
        out = []
        for k in range(iterations + 5):
            with lock:
                state.update(done=0, end=0.0)
            done.clear()
            t0 = time.perf_counter()
            for f in floors:
                f.start(pattern, k)
            if not done.wait(5):
                raise RuntimeError(f"floor {pattern} with {n} members did not complete")
            out.append(state["end"] - t0)
            time.sleep(0.002)
        return out[5:]  # the first few warm the routes up
    finally:
        for f in floors:
            f.close()
        for s in sessions:
            s.close()


class _Ends(Observer):
    """Each agent's telemetry (a real agent's state traffic), and when each member committed."""

    nested = False

    def __init__(self, telemetry: dict[str, Telemetry]) -> None:
        self.telemetry = telemetry
        self.ends: dict[str, float] = {}

    def stack(self, run: GraphRun, frames: tuple[Frame, ...]) -> None:
        self.telemetry[run.me].stack(run, frames)

    def interaction_started(self, run: GraphRun, ctx: InteractionContext) -> None:
        self.telemetry[run.me].interaction_started(run, ctx)

    def interaction_ended(self, run: GraphRun, ctx: InteractionContext, seconds: float, outcome: str) -> None:
        if run.depth == 0:
            self.ends[run.me] = asyncio.get_running_loop().time()
        self.telemetry[run.me].interaction_ended(run, ctx, seconds, outcome)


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
    endpoints: tuple[str, ...], n: int, protocol: str, iterations: int, *, share: bool = True
) -> tuple[list[float], dict[str, float], float, float]:
    """Latencies (s) of ``protocol`` among n agents with their state traffic on; messages sent per
    decision by type, bytes sent, and team messages received (all agents) per decision.
    ``share``: the agents share one zenoh session (False: one session per agent)."""
    robots = [f"r{i:02d}" for i in range(n)]
    buses = [Bus("bench", r, BusConfig(connect=endpoints, share_session=share)) for r in robots]
    world = KinematicWorld()
    telemetry = {r: Telemetry(r, b, world.add(r, 0.0, 600.0 * i, 0.0)) for i, (r, b) in enumerate(zip(robots, buses))}  # noqa: B905
    await asyncio.gather(*(b.start(monitor_states=True) for b in buses))
    try:
        for b in buses:
            missing = await b.membership.wait_for(robots, 20)
            if missing:
                raise RuntimeError(f"{len(missing)} agents never came alive")
        lib = Library()
        graph = point_graph(protocol)
        loop = asyncio.get_running_loop()
        lat = []
        warm = 3

        def counts() -> tuple[list[dict[str, int]], int, int]:
            team = sum(b.counters.received - b.counters.state_received for b in buses)
            return [dict(b.counters.by_tag) for b in buses], sum(b.counters.sent_bytes for b in buses), team

        before = counts()
        async with asyncio.TaskGroup() as tg:
            helpers = [tg.create_task(world.run()), *(tg.create_task(t.run()) for t in telemetry.values())]
            for t in telemetry.values():
                t.running = True
            obs = _Ends(telemetry)
            # one Control per agent for every iteration, as a real agent keeps one for its mission:
            # each run opens the point anew under the next count, so an instance id is never reused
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
                )
                for r, b in zip(robots, buses, strict=True)
            ]
            freeze_startup()  # as bite run's in-process team does once its agents are built
            for k in range(iterations + warm):
                obs.ends.clear()
                t0 = loop.time()
                async with asyncio.timeout(30):
                    await asyncio.gather(*(c.run() for c in controls))
                if k >= warm:
                    lat.append(max(obs.ends.values()) - t0)
                if k == warm - 1:
                    before = counts()
            await asyncio.sleep(0.05)  # the last decision's own messages come back
            for h in helpers:
                h.cancel()
        after = counts()
        per: dict[str, float] = defaultdict(float)
        for now, was in zip(after[0], before[0], strict=True):
            for tag, count in now.items():
                per[tag] += (count - was.get(tag, 0)) / iterations
        return lat, dict(per), (after[1] - before[1]) / iterations, (after[2] - before[2]) / iterations
    finally:
        await asyncio.gather(*(b.close() for b in buses))


async def run(quick: bool) -> dict[str, Any]:
    """Benchmarks 1b (in one process, up to N = 50) and 2."""
    sizes = [3] if quick else [3, 5, 10, 20, 50]
    iters = {3: 200, 5: 200, 10: 100, 20: 60, 50: 30}
    floors = {"SF8": "a2a", "S1": "call", "S2": "call"}
    out: dict[str, Any] = {"latency": [], "messages": []}
    async with Router() as router:
        ep = router.endpoints
        for n in sizes:
            it = 10 if quick else iters[n]
            row: dict[str, Any] = {"n": n}
            for pattern in sorted(set(floors.values())):
                row[pattern] = summary_ms(await asyncio.to_thread(floor, ep, n, it, pattern))
            for proto in ("SF8", "S1", "S2", "SF1"):
                lat, per, nbytes, team_rx = await through_bite(ep, n, proto, it)
                row[proto] = {**summary_ms(lat), "team_rx": round(team_rx, 1)}
                if n <= 10:
                    out["messages"].append(_message_row(n, proto, per, nbytes))
            for proto, pattern in floors.items():
                row[proto]["over_floor_p50"] = round(row[proto]["p50_ms"] / row[pattern]["p50_ms"], 2)
            out["latency"].append(row)
            print(f"  decisions in one process: N={n} done", flush=True)
        extra = ["SF4", "SF5", "SF7", "SF9", "SF2", "SF3", "SF6", "S3"]
        for n in [3] if quick else [3, 5, 10]:
            for proto in extra:
                lat, per, nbytes, _ = await through_bite(ep, n, proto, 10 if quick else 30)
                out["messages"].append(_message_row(n, proto, per, nbytes, latency=summary_ms(lat)))
    return out
