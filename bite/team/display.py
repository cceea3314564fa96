"""What a person sees during a team run: a live table on a terminal, lines otherwise; a summary."""

from __future__ import annotations

import sys
import time
from typing import IO

from rich.console import Console
from rich.live import Live
from rich.table import Table

from ..bus import RobotState
from ..spec import Team
from .runner import TeamReport

__all__ = ["TeamDisplay", "describe_team", "summary"]


class TeamDisplay:
    """Shows each robot's status, behavior stack and running interaction as they change."""

    def __init__(self, robots: list[str], out: IO[str] | None = None, *, live: bool | None = None) -> None:
        self.out = out or sys.stdout
        self.robots = robots
        self.states: dict[str, RobotState] = {}
        self._seen: dict[str, tuple[str, tuple[str, ...], str]] = {}
        self._t0 = time.monotonic()
        self.live = self.out.isatty() if live is None else live
        self._live: Live | None = None

    def __enter__(self) -> TeamDisplay:
        if self.live:
            self._live = Live(self._table(), console=Console(file=self.out), refresh_per_second=8, transient=False)
            self._live.__enter__()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Stop the live table (its last view stays on the terminal); again, nothing happens."""
        if self._live is not None:
            self._live.update(self._table())
            self._live.__exit__(None, None, None)
            self._live = None

    def update(self, state: RobotState) -> None:
        """Take a robot's state (called for every state message)."""
        old = self.states.get(state.sender)
        if old is not None and old.seq > state.seq and state.status == "running":
            return  # out of order
        self.states[state.sender] = state
        key = (state.status, tuple(state.stack), state.interaction)
        if self._seen.get(state.sender) == key:
            if self._live is not None:
                self._live.update(self._table())
            return
        self._seen[state.sender] = key
        if self._live is not None:
            self._live.update(self._table())
        else:
            t = time.monotonic() - self._t0
            stack = " > ".join(state.stack) or "-"
            extra = f"   [{state.interaction}]" if state.interaction else ""
            err = f"   {state.error}" if state.error else ""
            print(f"{t:7.2f}s  {state.sender:<6} {state.status:<8} {stack}{extra}{err}", file=self.out, flush=True)

    def _table(self) -> Table:
        table = Table(title=f"team  ({time.monotonic() - self._t0:5.1f} s)", expand=False)
        for col in ("robot", "status", "behavior stack", "interaction", "x, y (mm)"):
            table.add_column(col)
        for r in self.robots:
            s = self.states.get(r)
            if s is None:
                table.add_row(r, "-", "", "", "")
                continue
            pose = f"{s.pose[0]:7.0f}, {s.pose[1]:6.0f}" if len(s.pose) == 3 else ""
            table.add_row(r, s.status, " > ".join(s.stack), s.interaction, pose)
        return table


def interrupt_lines(report: TeamReport) -> list[str]:
    """One line per interrupt the team lived: the behavior, the handler, who detected it, how many
    members switched and the switch lag (first detection to the last member switched)."""
    seen: dict[tuple[str, str, str, float], list[float]] = {}
    for r in report.reports:
        for p in r.stats.preemptions:
            seen.setdefault((p.behavior, p.handler, p.cause_robot, p.detected_at), []).append(p.switched_at)
    out = []
    for (behavior, handler, cause, detected), switched in sorted(seen.items(), key=lambda kv: kv[0][3]):
        lag = (max(switched) - detected) * 1000
        out.append(
            f"interrupt           {behavior} -> {handler}, seen by {cause}: "
            f"{len(switched)} member(s) switched within {lag:.1f} ms"
        )
    unacked = [u for r in report.reports for u in r.stats.unacked]
    if unacked:
        out.append("  not acknowledged  " + ", ".join(unacked))
    return out


def summary(report: TeamReport, *, debug: bool = False) -> str:
    """The end-of-run summary, as printed by ``bite run`` (with user-code tracebacks when ``debug``)."""
    spent = report.mean("decide_s") + report.mean("allocate_s") + report.mean("terminate_s")
    lines = [
        f"configuration       {report.configuration or '(as written)'}",
        f"result              {'completed' if report.ok else 'FAILED'}",
        f"task time           {report.robot_task_s:8.2f} s of robot time"
        + (f" ({report.task_s:.2f} s wall clock at speed x{report.speed:g})" if report.speed != 1 else ""),
        "interaction time    per robot, mean, wall clock",
        f"  decide            {report.mean('decide_s'):8.3f} s",
        f"  allocate          {report.mean('allocate_s'):8.3f} s",
        f"  terminate         {report.mean('terminate_s'):8.3f} s",
        f"  total             {spent:8.3f} s",
        f"decisions           {int(report.mean('decisions'))} per robot ({int(report.total('fallbacks'))} fell back)",
        f"messages sent       {int(report.total('messages'))} ({int(report.total('bytes'))} bytes), coordination only",
    ]
    kinds = report.kinds()
    if kinds:
        lines.append("  by type           " + ", ".join(f"{k} {n}" for k, n in kinds.items()))
    fe_mean, fe_max = report.extra("formation_error.mean"), report.extra("formation_error.max", "max")
    if fe_mean is not None and fe_max is not None:
        lines.append(
            f"formation error     mean {fe_mean:.0f} mm, worst {fe_max:.0f} mm (followers' view of their slots)"
        )
    if report.world is not None:
        walked = ", ".join(f"{r.robot} {report.distance(r.robot) / 1000:.2f} m" for r in report.reports)
        lines.append(f"distance covered    {walked}; collisions {report.world.collisions}")
    walk_hz = report.extra("adapter.walk_records_per_s")
    if walk_hz is not None:
        ws_hz = report.extra("adapter.worldstate_per_s") or 0.0
        head_hz = report.extra("adapter.head_records_per_s") or 0.0
        reconnects = int(sum(r.stats.extras.get("adapter.reconnects", 0) for r in report.reports))
        lines.append(
            f"AIBO adapter        per robot, wall clock: {walk_hz:.0f} walk records/s, {head_hz:.0f} head records/s,"
            f" {ws_hz:.0f} WorldState packets/s; {reconnects} reconnects"
        )
    lines += interrupt_lines(report)
    rejected: dict[str, int] = {}
    for r in report.reports:
        for why, n in r.stats.rejected.items():
            rejected[why] = rejected.get(why, 0) + n
    if rejected:
        lines.append("messages rejected   " + ", ".join(f"{why} ({n})" for why, n in sorted(rejected.items())))
    dropped = int(report.total("dropped"))
    if dropped:
        lines.append(f"messages dropped    {dropped} (malformed, spoofed or overflow)")
    splits = report.splits
    if splits:
        verdict = "the mission failed" if report.on_split == "fail" else "on_split: warn"
        lines.append(f"SPLITS              {len(splits)} decision(s) committed differently ({verdict}):")
        lines += [f"  {s}" for s in splits]
    for r in report.reports:
        if r.status != "done":
            lines.append(f"robot {r.robot}: {r.status}: {r.error}")
            if debug and r.traceback:
                lines.append(r.traceback.rstrip())
    return "\n".join(lines)


def describe_team(team: Team) -> str:
    """What ``bite check`` prints of a spec that passed: mission, robots, subteams, behaviors,
    facts, configurations, every point with its protocol, and each interrupt and subteam binding."""
    s, g = team.spec, team.graph
    atomic = sum(1 for b in g.behaviors.values() if b.atomic)
    composite = len(g.behaviors) - atomic
    subteams = ", ".join(f"{k} {{{', '.join(v)}}}" for k, v in s.subteams.items()) or "(whole team and singletons)"
    lines = [
        f"  mission     {s.mission}",
        f"  robots      {', '.join(team.robots)}",
        f"  subteams    {subteams}",
        f"  behaviors   {len(g.behaviors)} ({atomic} atomic, {composite} with children), start: {g.start}",
        f"  facts       {', '.join(s.facts) or '-'}",
        f"  configuration {team.configuration or '(as written)'}; available: {', '.join(s.configurations) or '-'}",
        "  points",
    ]
    for b, p in g.points():
        label = f" [{p.label}]" if p.label else ""
        lines.append(f"    {b.name:<14} {p.kind:<9} {p.protocol}{label}")
    for b in g.behaviors.values():  # interrupts and subteam bindings (docs/spec.md)
        for it in b.interrupts:
            lines.append(f"  interrupt   {b.name}: when {it.when} -> {it.do} (resume: {it.resume})")
        if b.subteam:
            lines.append(f"  bound       {b.name} is run by subteam {b.subteam}")
    return "\n".join(lines)
