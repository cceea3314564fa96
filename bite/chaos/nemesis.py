"""The nemesis: a seeded plan of one fault per run, and its injection into a running team.

A :class:`FaultPlan` is drawn from the fault's name, the run's seed, the robots, the lease and the
mission's span, so a failing run is replayed from its seed (and that span) alone. Every fault
starts ``at`` seconds after the mission started (the first robot reported ``running``): within
the first 15-60 % of the span an undisturbed run of the same team took (``span_s``; without it,
0.5-3 s), so it lands while the mission runs, and, when it has a duration, is healed after it, so
the run can also show whether the team recovers (Jepsen's final heal).

A fault that cannot be applied when its time comes (its target, or every agent, has already
exited) is not applied: :func:`inject` notes ``fault_not_applied`` with the reason, and the run
is reported as such, never as passed.

============== =================================================================================
fault          what happens
============== =================================================================================
kill           SIGKILL one robot's agent (crash-stop)
pause          SIGSTOP one robot, SIGCONT after 0.4 x lease (even seed) or 2.5 x lease (odd seed)
partition      blackhole the links of a non-empty proper subset of robots for 0.5-3 x lease
delay          every link gets 100 ms + 0..200 ms of jitter for 4 s
loss           every link gets the ``lossy`` profile (stalls standing in for loss) for 4 s
router-restart SIGKILL the router, start it again on the same port after 1-3 s
forge          a forging client sends invalid and valid results, ``done``s, informs, garbage, tokens
flood          the forging client sends 5,000 messages for instances that do not exist
duplicate      a second agent with a real robot's id, started with the team (even seed) or later
kill-detector  SIGKILL the robot that raised the first interrupt, the moment its alarm is seen on
               the router (bite.chaos.interrupts; not applied on a spec without interrupts)
site-cut       a mesh of 3 site routers; the links between one site and the others are cut for
               0.5-3 x lease, its robots still linked to their own router (:mod:`.sites`)
none           nothing (the undisturbed run that measures the mission's span)
============== =================================================================================
"""

from __future__ import annotations

import asyncio
import random
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Protocol

from .linkprofile import PROFILES, LinkProfile

__all__ = ["FAULTS", "NONE", "QUICK", "Cluster", "FaultPlan", "inject", "not_applicable", "plan"]

FAULTS = (
    "kill",
    "pause",
    "partition",
    "delay",
    "loss",
    "router-restart",
    "forge",
    "flood",
    "duplicate",
    "kill-detector",
    "site-cut",
)
QUICK = ("kill", "pause", "forge")
NONE = "none"  # an undisturbed run (the baseline that measures the mission's span)
DELAY = LinkProfile("delay-fault", delay_ms=100.0, jitter_ms=200.0)
FLOOD = 5000


@dataclass(frozen=True)
class FaultPlan:
    """One run's fault: which, when (s after the mission started), on whom, for how long."""

    fault: str
    seed: int
    at: float
    duration: float = 0.0
    targets: tuple[str, ...] = ()
    detail: dict[str, str] = field(default_factory=dict)

    def describe(self) -> str:
        """One line for logs and tables."""
        who = ",".join(self.targets) or "-"
        extra = " ".join(f"{k}={v}" for k, v in self.detail.items())
        return f"{self.fault} on {who} at {self.at:.2f}s for {self.duration:.2f}s {extra}".rstrip()


def plan(fault: str, seed: int, robots: Sequence[str], lease_s: float, span_s: float | None = None) -> FaultPlan:
    """The fault ``fault`` for the run with ``seed`` (deterministic); ``span_s``: how long the
    mission runs undisturbed, which the start of the fault falls within (``none``: no fault)."""
    if fault == NONE:
        return FaultPlan(NONE, seed, 0.0)
    if fault not in FAULTS:
        raise ValueError(f"unknown fault {fault!r}; known: {', '.join(FAULTS)}")
    rng = random.Random(f"{fault}:{seed}")
    at = round(rng.uniform(0.15, 0.6) * span_s if span_s else rng.uniform(0.5, 3.0), 2)
    one = (rng.choice(list(robots)),)
    if fault == "site-cut":
        from .sites import cut_plan  # it builds on this module's FaultPlan

        return cut_plan(seed, robots, lease_s, at)
    if fault == "kill":
        return FaultPlan(fault, seed, at, 0.0, one)
    if fault == "kill-detector":  # at once: it waits for the first alarm (bite.chaos.interrupts)
        return FaultPlan(fault, seed, 0.0, 0.0)
    if fault == "pause":
        longer = seed % 2 == 1
        d = lease_s * (2.5 if longer else 0.4)
        return FaultPlan(fault, seed, at, round(d, 2), one, {"vs_lease": "longer" if longer else "shorter"})
    if fault == "partition":
        k = rng.randint(1, max(1, len(robots) - 1))
        side = tuple(sorted(rng.sample(list(robots), k)))
        return FaultPlan(fault, seed, at, round(rng.uniform(0.5, 3.0) * lease_s, 2), side)
    if fault in ("delay", "loss"):
        return FaultPlan(fault, seed, at, 4.0, tuple(robots))
    if fault == "router-restart":
        return FaultPlan(fault, seed, at, round(rng.uniform(1.0, 3.0), 2))
    if fault == "duplicate":
        same = seed % 2 == 0
        later = min(2.0, round(0.4 * span_s, 2)) if span_s else 2.0
        return FaultPlan(fault, seed, 0.0 if same else later, 0.0, one, {"start": "together" if same else "later"})
    if fault == "flood":
        return FaultPlan(fault, seed, at, 0.0, (), {"messages": str(FLOOD)})
    return FaultPlan(fault, seed, at, 2.0, one)  # forge: the victim's token is faked for 2 s


class Cluster(Protocol):
    """What the nemesis acts on (the runner's running team)."""

    def kill(self, robot: str) -> None: ...
    def pause(self, robot: str) -> None: ...
    def resume(self, robot: str) -> None: ...
    def blackhole(self, robot: str, on: bool) -> None: ...
    def cut_site(self, site: str, on: bool) -> None: ...
    def shape(self, robot: str, profile: LinkProfile | None) -> None: ...
    async def stop_router(self) -> None: ...
    async def start_router(self) -> None: ...
    async def start_duplicate(self, robot: str) -> None: ...
    async def forge(self, victim: str) -> None: ...
    def withdraw_forged_tokens(self) -> None: ...
    async def flood(self, count: int) -> None: ...
    async def kill_detector(self) -> None: ...
    def note(self, event: str, **detail: object) -> None: ...
    def running(self, process: str) -> bool: ...


def not_applicable(p: FaultPlan, cluster: Cluster, robots: Sequence[str]) -> str:
    """Why ``p`` cannot be applied now ("" when it can): its target or every agent has exited."""
    if not any(cluster.running(r) for r in robots):
        return f"every agent had exited before {p.at:.2f} s"
    if p.fault in ("kill", "pause", "partition", "forge"):
        gone = [t for t in p.targets if not cluster.running(t)]
        if gone:
            return f"{', '.join(gone)} had exited before {p.at:.2f} s"
    return ""


async def inject(p: FaultPlan, cluster: Cluster, robots: Sequence[str] = ()) -> None:
    """Apply ``p`` now (the caller waited ``p.at``), heal after its duration; notes each step.

    With ``robots`` (the team), a fault that cannot be applied any more is not: ``fault_not_applied``
    is noted with the reason instead.
    """
    why = not_applicable(p, cluster, robots) if robots else ""
    if why:
        cluster.note("fault_not_applied", fault=p.fault, why=why)
        return
    cluster.note("fault_start", fault=p.fault, targets=list(p.targets), duration=p.duration)
    try:
        await _apply(p, cluster)
    finally:
        cluster.note("fault_end", fault=p.fault)


async def _apply(p: FaultPlan, cluster: Cluster) -> None:
    f = p.fault
    if f == "kill":
        cluster.kill(p.targets[0])
    elif f == "pause":
        cluster.pause(p.targets[0])
        try:
            await asyncio.sleep(p.duration)
        finally:
            cluster.resume(p.targets[0])
    elif f == "partition":
        for r in p.targets:
            cluster.blackhole(r, True)
        try:
            await asyncio.sleep(p.duration)
        finally:
            for r in p.targets:
                cluster.blackhole(r, False)
    elif f == "site-cut":
        cluster.cut_site(p.detail["site"], True)
        try:
            await asyncio.sleep(p.duration)
        finally:
            cluster.cut_site(p.detail["site"], False)
    elif f in ("delay", "loss"):
        profile = DELAY if f == "delay" else PROFILES["lossy"]
        for r in p.targets:
            cluster.shape(r, profile)
        try:
            await asyncio.sleep(p.duration)
        finally:
            for r in p.targets:
                cluster.shape(r, None)
    elif f == "router-restart":
        await cluster.stop_router()
        try:
            await asyncio.sleep(p.duration)
        finally:
            await cluster.start_router()
    elif f == "duplicate":
        await cluster.start_duplicate(p.targets[0])
    elif f == "forge":
        await cluster.forge(p.targets[0])
        await asyncio.sleep(p.duration)
        cluster.withdraw_forged_tokens()
        await cluster.forge(p.targets[0])  # a second round, on the instances seen meanwhile
    elif f == "flood":
        await cluster.flood(FLOOD)
    elif f == "kill-detector":
        await cluster.kill_detector()
