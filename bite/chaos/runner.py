"""Running a team under one fault: router process, link proxies, agents, tap, nemesis, checker.

One :func:`run_once` is one run of Jepsen's loop on this machine: a ``bite router`` OS process of
its own (so the nemesis can kill and restart it), one :class:`~bite.chaos.proxy.LinkProxy` per
agent between it and the router, every robot a ``bite-agent`` OS process (kinematic driver by
default), a :class:`~bite.bus.tap.Tap` straight on the router recording the
:class:`~bite.chaos.history.History`, and the nemesis injecting the run's
:class:`~bite.chaos.nemesis.FaultPlan` once the mission runs. The run ends when every agent has
exited, or at the cap (then what is left is killed and reported as hung); the history is written
to ``out`` and checked. :func:`run_chaos` does that for every fault and run and gathers the
:class:`~bite.chaos.report.ChaosResult`.

With ``lab=True`` the run is deployed as a lab (:mod:`.lab`): the router runs the lab config
(mutual TLS, the ACL), each agent connects through its proxy with its own certificate, the tap
and the witness as the operator, and the forgery comes from two clients: ``mallory`` (a valid
certificate no ACL rule names) and ``insider-<robot>`` (a real robot's certificate, forging
under the other robots' keys). On a plain router one ``stranger`` forges. A
:class:`~bite.chaos.witness.Witness` counts which forged messages reached the team.
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import signal
import time
import zlib
from collections.abc import Callable, Sequence
from dataclasses import replace
from pathlib import Path

import msgspec
import structlog

from ..agent.assembly import start_pose
from ..agent.config import AgentConfig, read_report
from ..bus import BusConfig
from ..bus.messages import DecisionRecord
from ..bus.session import free_port
from ..bus.tap import Tap
from ..robots import DriverChoice, driver_options
from ..robots.aibo import FleetConfig, SimFleet, free_block
from ..robots.aibo.plugin import AiboOptions
from ..spec import Team
from ..team.runner import agent_command
from .checker import check, claimed
from .forge import Forger
from .history import AgentEnd, History
from .interrupts import DetectorKiller
from .lab import OPERATOR, STRANGER, Lab
from .linkprofile import LinkProfile
from .nemesis import NONE, FaultPlan, inject, plan
from .procs import RouterProcess, rejections
from .proxy import LinkProxy
from .report import ChaosResult, RunResult
from .sites import SiteMesh
from .witness import Witness

__all__ = ["mission_span", "run_cap", "run_chaos", "run_once"]

_log = structlog.get_logger("bite.chaos")
STOP_GRACE = 3.0
FORGE_CAP = 60.0  # the default cap of a plain-router forge run (see run_chaos)


class _Run:
    """The running team of one run; the nemesis acts on it through the Cluster methods."""

    def __init__(
        self,
        team: Team,
        template: AgentConfig,
        p: FaultPlan,
        folder: Path,
        link: LinkProfile | None = None,
        lab: Lab | None = None,
    ) -> None:
        self.link = link
        self.team = team
        self.template = template
        self.plan = p
        self.folder = folder
        self.lab = lab
        self.history = History(p.fault, p.seed, list(team.robots), lab=lab is not None)
        self.detector = DetectorKiller(team)  # the kill-detector fault (bite.chaos.interrupts)
        port = lab.port if lab is not None else free_port()
        self.router = RouterProcess(port, folder / "router.log", lab.router_file if lab is not None else None)
        self.mesh = SiteMesh(team.robots, folder, p.seed) if p.fault == "site-cut" else None
        if self.mesh is not None:  # site 0's router is the harness's (the tap's, the forgers')
            self.router = self.mesh.routers[0]
        self.upstream = ("127.0.0.1", self.router.port)
        self.proxies: dict[str, LinkProxy] = {}
        self.procs: dict[str, asyncio.subprocess.Process] = {}
        self.ended: dict[str, float] = {}
        self.forgers: list[Forger] = []
        self.witness: Witness | None = None
        self.sims: SimFleet | None = None
        self.started = asyncio.Event()
        self.lease_ms = template.bus.lease_ms
        self._all_ended = asyncio.Event()
        self._relays: list[asyncio.Task[None]] = []
        self._tg = asyncio.TaskGroup()

    # -- the Cluster protocol ---------------------------------------------------------------------

    def note(self, event: str, **detail: object) -> None:
        self.history.note(time.time(), event, **detail)
        _log.info(event, run=f"{self.plan.fault}-{self.plan.seed}", **detail)

    def _signal(self, process: str, sig: signal.Signals) -> None:
        p = self.procs.get(process)
        if p is not None and p.returncode is None:
            with contextlib.suppress(ProcessLookupError):
                os.kill(p.pid, sig)

    def running(self, process: str) -> bool:
        p = self.procs.get(process)
        return p is not None and p.returncode is None and process not in self.ended

    def kill(self, robot: str) -> None:
        self._signal(robot, signal.SIGKILL)
        self.note("killed", process=robot)

    def pause(self, robot: str) -> None:
        self._signal(robot, signal.SIGSTOP)
        self.note("paused", process=robot)

    def resume(self, robot: str) -> None:
        self._signal(robot, signal.SIGCONT)
        self.note("resumed", process=robot)

    def blackhole(self, robot: str, on: bool) -> None:
        self.proxies[robot].blackhole(on)

    def cut_site(self, site: str, on: bool) -> None:
        assert self.mesh is not None, "a site-cut run deploys a mesh"
        self.mesh.cut(int(site.removeprefix("site")), on)
        self.note("site_cut" if on else "site_healed", site=site)

    def shape(self, robot: str, profile: LinkProfile | None) -> None:
        proxy = self.proxies[robot]
        proxy.shape(profile or proxy.base)

    async def stop_router(self) -> None:
        await self.router.kill()
        self.note("router_killed")

    async def start_router(self) -> None:
        await self.router.start()
        self.note("router_started")

    async def start_duplicate(self, robot: str) -> None:
        await self._start_agent(robot, f"{robot}#dup")

    async def forge(self, victim: str) -> None:
        for f in self.forgers:
            await f.forge(victim)

    def withdraw_forged_tokens(self) -> None:
        for f in self.forgers:
            f.withdraw_tokens()

    async def kill_detector(self) -> None:
        await self.detector.run(self, within=self.team.spec.settings.mission_timeout)

    async def flood(self, count: int) -> None:
        for f in self.forgers:
            await f.flood(count)

    # -- who connects how ------------------------------------------------------------------------

    def _client(self, name: str) -> BusConfig:
        """A harness client of the router: with ``name``'s certificate in lab mode, plain otherwise."""
        if self.lab is not None:
            return self.lab.client(name, self.lease_ms)
        return BusConfig(connect=(self.router.endpoint,), lease_ms=self.lease_ms)

    async def _open_forgers(self) -> None:
        """The witness, then the forging clients (two in lab mode, one otherwise)."""
        mission, robots = self.team.spec.mission, self.team.robots
        self.witness = await Witness(mission, self._client(OPERATOR)).__aenter__()
        who: list[tuple[str, str | None, BusConfig]]
        if self.lab is None:
            who = [("stranger", None, self._client("stranger"))]
        else:  # the insider holds the certificate of a robot that is not the plan's victim
            insider = next((r for r in robots if r not in self.plan.targets), robots[0])
            who = [(STRANGER, None, self._client(STRANGER)), (f"insider-{insider}", insider, self._client(insider))]
        for name, identity, config in who:
            f = Forger(mission, config, robots, name=name, identity=identity, witness=self.witness, team=self.team)
            self.forgers.append(await f.__aenter__())
            self.note("forger", name=name, certificate=identity or (name if self.lab else "none"))

    # -- the run --------------------------------------------------------------------------------

    async def _start_agent(self, robot: str, process: str) -> None:
        upstream = self.mesh.upstream(robot) if self.mesh is not None else self.upstream
        proxy = LinkProxy(process, upstream, self.link, seed=zlib.crc32(f"{self.plan.seed}:{process}".encode()))
        self.proxies[process] = proxy
        self._relays.append(self._tg.create_task(proxy.serve(), name=f"proxy:{process}"))
        endpoint = Lab.endpoint(proxy.port) if self.lab is not None else proxy.endpoint
        tls = self.lab.agent_tls(robot) if self.lab is not None else {}  # a duplicate holds the robot's own
        bus = msgspec.structs.replace(self.template.bus, connect=(endpoint,), zenoh_config=None, **tls)
        cfg = msgspec.structs.replace(self.template, robot=robot, bus=bus)
        if self.sims is not None and cfg.driver is not None and cfg.driver.kind == "aibo":
            offset = self.sims.config.ports.controller - 10020
            where = {"host": self.sims.host(robot), "port_offset": offset}
            cfg = msgspec.structs.replace(cfg, driver=DriverChoice("aibo", {**cfg.driver.options, **where}))
        safe = process.replace("#", "-")
        (self.folder / f"{safe}.report.json").unlink(missing_ok=True)  # a report left by an earlier run lies
        cmd = agent_command(cfg, self.folder / f"{safe}.report.json")
        env = {**os.environ, "PYTHONUNBUFFERED": "1"}
        with (self.folder / f"{safe}.log").open("wb") as log:
            proc = await asyncio.create_subprocess_exec(*cmd, env=env, stdout=log, stderr=log, start_new_session=True)
        self.procs[process] = proc
        self.note("started", process=process, pid=proc.pid)
        self._tg.create_task(self._reap(process, proc), name=f"reap:{process}")

    async def _reap(self, process: str, proc: asyncio.subprocess.Process) -> None:
        await proc.wait()
        self.ended[process] = time.time()
        if len(self.ended) == len(self.procs):
            self._all_ended.set()

    async def _record(self, tap: Tap) -> None:
        async for event in tap.events():
            self.history.record(event)
            self.detector.seen(event)
            msg = event.message
            for f in self.forgers:  # in lab mode a forger cannot subscribe: it learns from the tap
                f.learn(event.key)
                if isinstance(msg, DecisionRecord):
                    f.learn_instance(msg.subteam, msg.instance)
            if self.history.started and not self.started.is_set():
                self.started.set()

    async def _nemesis(self, join_s: float) -> None:
        p = self.plan
        if p.fault == NONE or (p.fault == "duplicate" and p.at == 0.0):
            return  # no fault, or started with the team
        try:
            async with asyncio.timeout(join_s):
                await self.started.wait()
        except TimeoutError:
            self.note("never_started")
            return
        await asyncio.sleep(p.at)
        await inject(p, self, self.team.robots)

    async def run(self, cap_s: float) -> None:
        """Run the team under the plan until every agent exited, or ``cap_s``."""
        self.note(
            "plan", **{"fault": self.plan.fault, "at": self.plan.at, "lab": self.lab is not None, **self.plan.detail}
        )
        await self.router.start()
        tap = Tap(self.team.spec.mission, self._client(OPERATOR))
        try:
            await tap.start()
            if self.plan.fault in ("forge", "flood"):
                await self._open_forgers()
            drive = self.template.driver
            if drive is not None and drive.kind == "aibo":
                aibo = driver_options("aibo", drive.options)
                assert isinstance(aibo, AiboOptions)
                base = FleetConfig(seed=self.plan.seed)
                self.sims = SimFleet(
                    [(r, start_pose(self.team, r)) for r in self.team.robots],
                    replace(
                        base,
                        model=aibo.model,
                        flavor=aibo.flavor or "5.x",
                        speed=self.template.speed,
                        block=free_block(base.ports, len(self.team.robots), base.block),
                    ),
                )
                await self.sims.start()
            async with asyncio.TaskGroup() as tg:
                self._tg = tg
                if self.mesh is not None:  # the links between sites relay, then the other sites start
                    self._relays += self.mesh.serve(tg)
                    await self.mesh.start_others()
                if self.sims is not None:
                    self._relays.append(tg.create_task(self.sims.world.run(), name="chaos:world"))
                recorder = tg.create_task(self._record(tap), name="chaos:tap")
                for r in self.team.robots:
                    await self._start_agent(r, r)
                if self.plan.fault == "duplicate" and self.plan.at == 0.0:
                    await self.start_duplicate(self.plan.targets[0])
                nemesis = tg.create_task(self._nemesis(self.team.spec.settings.join_timeout), name="chaos:nemesis")
                try:
                    async with asyncio.timeout(cap_s):
                        await self._all_ended.wait()
                        await nemesis  # a fault still healing (a pause's SIGCONT) completes first
                except TimeoutError:
                    self.note("cap_reached", cap_s=cap_s)
                finally:
                    nemesis.cancel()
                    for name in self.procs:
                        self._signal(name, signal.SIGCONT)  # never leave a stopped process behind
                    await self._stop_agents()
                    await asyncio.sleep(0.3)  # let the tap take the last records before it stops
                    recorder.cancel()
                    for t in self._relays:
                        t.cancel()
        finally:
            self.history.tap_malformed, self.history.tap_overflow = tap.malformed, tap.overflow
            self.history.forged = {f"{f.name}:{k}": n for f in self.forgers for k, n in f.sent.items()}
            if self.witness is not None:
                self.history.reached = dict(self.witness.reached)
            await tap.close()
            for f in self.forgers:
                await f.__aexit__(None, None, None)
            if self.witness is not None:
                await self.witness.__aexit__(None, None, None)
            if self.sims is not None:
                await self.sims.close()
            await (self.mesh.kill() if self.mesh is not None else self.router.kill())
        self._collect()

    async def _stop_agents(self) -> None:
        alive = {n: p for n, p in self.procs.items() if p.returncode is None}
        for n in alive:
            self.history.note(time.time(), "hung", process=n)
            self._signal(n, signal.SIGINT)
        if not alive:
            return
        try:
            async with asyncio.timeout(STOP_GRACE):
                await asyncio.gather(*(p.wait() for p in alive.values()))
        except TimeoutError:
            for n in alive:
                self._signal(n, signal.SIGKILL)
            await asyncio.gather(*(p.wait() for p in alive.values()))

    def _collect(self) -> None:
        hung = {str(n.detail["process"]) for n in self.history.noted("hung")}
        for process, proc in self.procs.items():
            robot = process.split("#")[0]
            safe = process.replace("#", "-")
            rep = read_report(self.folder / f"{safe}.report.json", robot, proc.returncode)
            log = (self.folder / f"{safe}.log").read_text(errors="replace")
            tb = log[log.rfind("Traceback (most recent call last)") :] if "Traceback (most recent" in log else ""
            error = rep.error
            if not error and rep.status != "done":
                error = " ".join(log.strip().splitlines()[-1:])[:300]
            if "no report" in error:
                tail = [ln for ln in log.strip().splitlines() if "error" in ln.lower()]
                error += f" ({tail[-1][:240]})" if tail else ""
            self.history.ends.append(
                AgentEnd(
                    robot=robot,
                    process=process,
                    exit_code=proc.returncode,
                    status=rep.status,
                    error=error,
                    traceback=tb or rep.traceback,
                    ended=self.ended.get(process, 0.0),
                    hung=process in hung,
                    dropped=rep.stats.dropped,
                    rejected=rejections(log),
                    preemptions=list(rep.stats.preemptions),
                )
            )


async def run_once(
    team: Team,
    template: AgentConfig,
    p: FaultPlan,
    folder: Path,
    *,
    cap_s: float = 60.0,
    grace_s: float = 2.0,
    link: LinkProfile | None = None,
    lab: bool = False,
) -> RunResult:
    """One run of ``team`` under ``p`` (every agent's link shaped by ``link``); history to ``folder``.

    With ``lab`` the run's router has mutual TLS and the lab ACL (a fresh PKI under ``folder/pki``).
    """
    await asyncio.to_thread(folder.mkdir, parents=True, exist_ok=True)
    setup = await asyncio.to_thread(Lab.make, team, folder, free_port()) if lab else None
    run = _Run(team, template, p, folder, link, setup)
    t0 = time.time()
    await run.run(cap_s)
    h = run.history
    violations = check(h, team, template.bus.lease_ms / 1e3, grace_s)
    h.write(folder / "history.json")
    (folder / "violations.txt").write_text("".join(f"{v.invariant}: {v.detail}\n" for v in violations))
    detect = None  # from the fault to the first agent, not itself faulted, that gave up
    start = h.noted("fault_start")
    if start:
        faulted = set(p.targets) if p.fault in ("kill", "pause", "partition") else set()
        reactions = [e.ended for e in h.ends if e.process not in faulted and e.status == "failed" and not e.hung]
        if reactions:
            detect = round(min(reactions) - start[0].t, 3)
    outcome = " ".join(f"{e.process}:{e.status}({e.exit_code})" for e in h.ends)
    not_applied = [str(n.detail.get("why", "")) for n in h.noted("fault_not_applied")]
    with_team = p.fault == "duplicate" and p.at == 0.0  # started with the team: no fault_start
    if p.fault != NONE and not with_team and not h.noted("fault_start") and not not_applied:
        not_applied = ["the mission never reported running" if h.noted("never_started") else "the run's cap came first"]
    team_ends = [e for e in h.ends if not e.process.endswith("#dup")]
    every_failed = bool(team_ends) and all(e.status != "done" for e in team_ends)
    stranded = [str(n.detail["process"]) for n in h.noted("stranded")]
    rejected: dict[str, int] = {}
    for e in h.ends:
        for k, n in e.rejected.items():
            rejected[k] = rejected.get(k, 0) + n
    return RunResult(
        p,
        violations,
        round(time.time() - t0, 2),
        outcome,
        detect,
        str(folder),
        rejected,
        h.denied(),
        h.forged,
        h.lab,
        stranded,
        not_applied[0] if not_applied else "",
        every_failed,
        len(h.noted("unclaimed_split")),
        sorted(claimed(h)),
        cap_s,
    )


def run_cap(team: Team, lease_s: float, grace_s: float, span_s: float | None = None) -> float:
    """How long a run may take by the spec's own bounds, before its agents count as hung.

    Twice the undisturbed mission (``span_s``, 10 s when not measured), plus every point's own
    bound once (its protocol's timeout + lease + grace: a fault may make each wait its timeout
    out, as S3's 30 s under a partition), plus the router outage the team rides through; at
    least 60 s.
    """
    points = 0.0
    for b in team.graph.behaviors.values():
        for point in b.points.values():
            try:
                timeout = team.library(point.protocol).timeout
            except Exception:  # a protocol that does not load is the spec check's to report
                timeout = 5.0
            points += timeout + lease_s + grace_s
    span = span_s if span_s else 10.0
    return round(max(60.0, 2 * span + points + team.spec.settings.router_outage), 1)


def mission_span(result: RunResult, history: History) -> float | None:
    """How long the undisturbed mission ran: from its first ``running`` state to the last exit."""
    ended = [e.ended for e in history.ends if e.ended]
    if not history.started or not ended or result.violations:
        return None
    return round(max(ended) - history.started, 2)


async def run_chaos(
    team: Team,
    template: AgentConfig,
    faults: Sequence[str],
    runs: int,
    seed: int,
    out: Path,
    *,
    cap_s: float | None = None,
    grace_s: float = 2.0,
    link: LinkProfile | None = None,
    progress: Callable[[RunResult], None] | None = None,
    lab: bool = False,
    span_s: float | None = None,
) -> ChaosResult:
    """Every fault ``runs`` times (seeds ``seed``, ``seed + 1``, ...); histories under ``out``.

    Without ``span_s`` an undisturbed run (fault ``none``, in ``out/none-<seed>``) comes first and
    measures how long the mission runs, so every fault is scheduled inside that span; it is
    checked and reported like the others. Without ``cap_s`` the cap is :func:`run_cap` (60 s at
    most for a plain-router ``forge``: a victim stranded by a valid forged inform may run until
    ``settings.mission_timeout``, which a longer cap would not reach either, only wait for).
    ``lab``: every run on a lab router (mutual TLS, ACL), see :func:`run_once`.
    """
    result = ChaosResult()
    lease_s = template.bus.lease_ms / 1e3
    if span_s is None:
        p = plan(NONE, seed, team.robots, lease_s)
        folder = out / f"{NONE}-{seed}"
        cap = cap_s if cap_s is not None else run_cap(team, lease_s, grace_s)
        r = await run_once(team, template, p, folder, cap_s=cap, grace_s=grace_s, link=link, lab=lab)
        result.runs.append(r)
        span_s = mission_span(r, History.read(folder / "history.json"))
        if progress is not None:
            progress(r)
    result.span_s = span_s
    result.cap_s = cap_s if cap_s is not None else run_cap(team, lease_s, grace_s, span_s)
    for fault in faults:
        for k in range(runs):
            p = plan(fault, seed + k, team.robots, lease_s, span_s)
            folder = out / f"{fault}-{seed + k}"
            cap = result.cap_s
            if fault == "forge" and not lab and cap_s is None:
                cap = min(
                    cap, FORGE_CAP
                )  # a stranded victim is judged by mission_timeout, which no default cap reaches
            r = await run_once(team, template, p, folder, cap_s=cap, grace_s=grace_s, link=link, lab=lab)
            result.runs.append(r)
            if progress is not None:
                progress(r)
    return result
