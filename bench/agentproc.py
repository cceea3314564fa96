"""One agent process of the separate-process benchmark (``python -m bench.agentproc``).

It joins mission ``bench`` as its own zenoh client of the router, with what a real agent runs
beside its kernel: the bus subscribed to the states published for its subteams, the telemetry that publishes
this robot's state on stack changes (and its heartbeat), a decision record per decision, and its
own kinematic world. It then runs what the controller says, one *slot* at a time: one iteration of
one pattern, which is ``null`` (nothing: the cost of being told and of answering), a floor
pattern (:mod:`bench.floor`, raw zenoh on the bus's session), ``bus`` (SF8's pattern through the
bus's channels alone, without the kernel: what bite's transport adds to the floor) or a protocol
decided through the kernel (a ``Control`` reaching a point bound to it, exactly as in the in-process benchmark).

With ``BENCH_PHASES`` set it also times the phases of each slot on the loop thread
(:mod:`bench.phases`) and reports them with the closing slot.

For every slot it answers on ``<root>/ctl/done/<robot>`` with when it started and finished
(``time.perf_counter``, one clock for every process of the machine) and its counters as they
were when the slot *started* (the CPU time of the process and of the loop's thread, messages
received): the controller charges each slot with the difference to the next
slot's, so the work that trails a slot (a late own message) is counted with it.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import time
from typing import Any

from bite.agent.assembly import freeze_startup
from bite.agent.telemetry import Telemetry
from bite.bus import Bus, BusConfig, Message
from bite.interactions import Library
from bite.kernel import Control, GraphRun, InteractionContext, TeamHierarchy
from bite.logs import configure_logging
from bite.robots import KinematicWorld

from .decisions import Instant, point_graph
from .floor import PATTERNS, Floor
from .phases import Phases

ROOT = "bite/bench"


class BusVote(Message, frozen=True, kw_only=True, tag="bus.vote"):
    """The ``bus`` pattern's vote: SF8's shape, under its own tag so it is counted apart."""

    choice: str
    candidates: list[str]


class _Observe(Telemetry):
    """The real agent's telemetry (its very hooks, as ``bite-agent`` observes with it), plus when
    this robot committed (depth 0)."""

    end = 0.0

    def interaction_ended(self, run: GraphRun, ctx: InteractionContext, seconds: float, outcome: str) -> None:
        if run.depth == 0:
            self.end = time.perf_counter()
        super().interaction_ended(run, ctx, seconds, outcome)


class AgentProc:
    """The bus, the telemetry and the floor of one robot, and the slot loop."""

    def __init__(self, robot: str, team: list[str], connect: str) -> None:
        self.robot = robot
        self.team = team
        self.bus = Bus("bench", robot, BusConfig(connect=(connect,)))
        world = KinematicWorld()
        for i, r in enumerate(team):
            world.place(r, 0.0, 600.0 * i, 0.0)
        self.world = world
        self.driver = world.add(robot, 0.0, 600.0 * team.index(robot), 0.0)
        self.telemetry = self.observe = _Observe(robot, self.bus, self.driver)
        self.library = Library()
        self.controls: dict[str, Control] = {}
        self._finished: dict[tuple[str, int], float] = {}
        self._waiting: dict[tuple[str, int], asyncio.Future[float]] = {}
        self.phases: Phases | None = None  # BENCH_PHASES: where each slot's loop time goes
        self.floor_on_loop = 0.0  # when the last floor slot's done reached the event loop

    def _floor_done(self, pattern: str, k: int, t: float) -> None:
        fut = self._waiting.pop((pattern, k), None)
        if fut is not None and not fut.done():
            fut.set_result(t)
        else:
            self._finished[(pattern, k)] = t

    async def _slot(self, floor: Floor, pattern: str, k: int) -> float:
        """Run one slot; the time this robot finished it."""
        if pattern == "null":
            return time.perf_counter()
        if pattern in PATTERNS:
            fut = asyncio.get_running_loop().create_future()
            self._waiting[(pattern, k)] = fut
            floor.start(pattern, k)
            t = self._finished.pop((pattern, k), None)
            if t is not None:
                self._waiting.pop((pattern, k), None)
            else:
                async with asyncio.timeout(10):
                    t = await fut
            self.floor_on_loop = time.perf_counter()  # the floor's done, handed over to this loop
            return t
        if pattern == "bus":
            return await self._bus_round(k)
        control = self.controls.get(pattern)
        if control is None:  # one per pattern for the whole run, as a real agent keeps one for its mission
            control = self.controls[pattern] = Control(
                point_graph(pattern),
                TeamHierarchy(self.team),
                self.robot,
                resolve=self.library,
                atomic=Instant,
                channels=self.bus,
                observer=self.observe,
                alive=self.bus.alive,
                instance_prefix=f"{pattern}.",
            )
        # every run opens its points anew under the next count ("SF8.…~vote~<k>"): every agent runs
        # every slot, so the counts agree, and an instance id is never reused (late ones are dropped)
        async with asyncio.timeout(10):
            await control.run()
        return self.observe.end

    async def _run_slot(self, floor: Floor, cmd: dict[str, Any]) -> float:
        pattern, k = cmd["p"], cmd["k"]
        phases = self.phases
        if phases is None or pattern == "null" or k < 0:
            return await self._slot(floor, pattern, k)
        if cmd.get("c"):  # the last warm-up slot (never measured): the loop thread's Python calls
            return float(await phases.count_calls(pattern, lambda: self._slot(floor, pattern, k)))
        return float(await phases.slot(pattern, cmd.get("m", True), lambda: self._slot(floor, pattern, k)))

    async def _bus_round(self, k: int) -> float:
        """SF8's message pattern through the bus alone (a channel, no kernel, no interaction):
        send a vote to all, wait for one from every member (a round, collected on zenoh's side)."""
        ch = self.bus.open("team", f"bus~{k}")
        try:
            ch.expect(BusVote, set(self.team))
            await ch.send(BusVote(sender=self.robot, instance=ch.instance, choice="x", candidates=["x", "y"]))
            got: set[str] = set()
            async with asyncio.timeout(10):
                while len(got) < len(self.team):
                    msg = await ch.receive()
                    if isinstance(msg, BusVote):
                        got.add(msg.sender)
            return time.perf_counter()
        finally:
            ch.close()

    async def run(self) -> None:
        """Join, announce readiness, then run slots until told to stop."""
        loop = asyncio.get_running_loop()
        await self.bus.start(states=True)  # as a real agent: the states published for its subteams
        missing = await self.bus.membership.wait_for(self.team, 120)
        if missing:
            raise SystemExit(f"{self.robot}: {sorted(missing)} never came alive")
        s = self.bus.session

        def done(p: str, k: int, t: float) -> None:
            loop.call_soon_threadsafe(self._floor_done, p, k, t)

        floor = Floor(s, ROOT, self.robot, self.team, self.team[0], done)
        freeze_startup()  # as bite-agent does once its agent is built
        cmds: asyncio.Queue[bytes] = asyncio.Queue(maxsize=64)
        go = s.declare_subscriber(
            f"{ROOT}/ctl/go", lambda smp: loop.call_soon_threadsafe(cmds.put_nowait, smp.payload.to_bytes())
        )
        self.telemetry.running = True
        c = self.bus.counters
        try:
            async with asyncio.TaskGroup() as tg:
                helpers = [tg.create_task(self.telemetry.run()), tg.create_task(self.world.run())]
                ready = tg.create_task(self._ready(s))
                while True:
                    cmd = json.loads(await cmds.get())
                    ready.cancel()
                    if cmd["p"] == "stop":
                        break
                    # CPU of the whole process (zenoh's threads too) and of this, the loop's, thread
                    cpu, loop_cpu = time.process_time(), time.thread_time()
                    snap = (c.received - c.state_received, c.state_received)
                    t0 = time.perf_counter()
                    t1 = await self._run_slot(floor, cmd)
                    report = {"j": cmd["j"], "t0": t0, "t1": t1, "cpu": cpu, "loop": loop_cpu}
                    if cmd["p"] in PATTERNS:  # a floor is done on zenoh's thread; when its loop heard it too
                        report["t1_loop"] = self.floor_on_loop
                    report |= {"team": snap[0], "state": snap[1]}
                    if cmd["k"] < 0:  # the closing slot: what every message type cost in receptions
                        report["rx_by_tag"] = {**c.received_by_tag, **floor.received}
                        if self.phases is not None:
                            report["phases"] = self.phases.report()
                    s.put(f"{ROOT}/ctl/done/{self.robot}", json.dumps(report).encode())
                for t in helpers:
                    t.cancel()
        finally:
            go.undeclare()
            floor.close()
            await self.bus.close()

    async def _ready(self, s: Any) -> None:
        while True:  # until the first go: the controller may have missed an earlier one
            s.put(f"{ROOT}/ctl/ready/{self.robot}", b"")
            await asyncio.sleep(0.5)


def main() -> None:
    summary = __doc__.splitlines()[0] if __doc__ else None
    p = argparse.ArgumentParser(prog="python -m bench.agentproc", description=summary)
    p.add_argument("--robot", required=True)
    p.add_argument("--team", required=True, help="every robot's id, comma separated; the first calls")
    p.add_argument("--connect", required=True, help="the router's endpoint")
    args = p.parse_args()
    configure_logging("error")
    agent = AgentProc(args.robot, args.team.split(","), args.connect)
    if os.environ.get("BENCH_PHASES"):
        agent.phases = Phases()
        agent.phases.install()
    out = os.environ.get("BENCH_PROFILE")  # a folder: profile the loop thread of every agent
    if not out:
        asyncio.run(agent.run())
        return
    import cProfile

    prof = cProfile.Profile(time.thread_time)  # CPU of the loop thread, not wall time
    prof.runcall(asyncio.run, agent.run())
    prof.dump_stats(os.path.join(out, f"{args.robot}.prof"))


if __name__ == "__main__":
    main()
