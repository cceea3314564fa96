"""What a ``bite chaos`` invocation found: one :class:`RunResult` per run, and the table.

:meth:`ChaosResult.table` is fault x invariant x runs x violations with the seeds of the failing
runs (each replays with ``--runs 1 --seed S``); :meth:`ChaosResult.figures` adds, per fault, the
median wall time, how fast the team reacted, the runs whose fault was not applied (never a pass),
the runs in which every agent failed with no violation (a fault under which no agreement is
promised: not a success either), and what the agents refused, by class; and, for
the runs with a forger, each forged class sent and how many of those the router denied (never
reached the team, as the witness saw it).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import msgspec

from .checker import INVARIANTS, Violation
from .nemesis import FaultPlan

__all__ = ["ChaosResult", "RunResult", "replay_command", "run_lines", "write_result"]


@dataclass
class RunResult:
    """One run: its plan, what the checker found, and a few measured figures."""

    plan: FaultPlan
    violations: list[Violation]
    wall_s: float
    outcome: str  # e.g. "a:done b:failed c:done"
    detect_s: float | None = None  # from the fault to the first unfaulted agent giving up
    folder: str = ""
    rejected: dict[str, int] = field(default_factory=dict)  # by class, summed over the agents
    denied: dict[str, int] = field(default_factory=dict)  # forged, never reached the team: "<forger>:<class>"
    sent: dict[str, int] = field(default_factory=dict)  # forged and sent: "<forger>:<class>"
    lab: bool = False  # the router had mutual TLS and the lab ACL
    stranded: list[str] = field(default_factory=list)  # still running at the cap, within the mission's bound
    not_applied: str = ""  # why the fault was not applied (its target or every agent had exited): not a pass
    every_failed: bool = False  # every agent of the team ended failed (or hung)
    unclaimed: int = 0  # splits of protocols that promise no agreement under this fault (reported by the team)
    agreeing: list[str] = field(default_factory=list)  # protocols that promise agreement under this fault
    cap_s: float = 0.0  # the run's own cap

    @property
    def mark(self) -> str:
        """The run's verdict in a few words: ``ok`` only when the fault was applied, nothing broke
        and the team did not simply fail where no agreement is promised."""
        if self.not_applied:
            return f"fault not applied ({self.not_applied}): not a pass"
        if self.violations:
            return f"{len(self.violations)} violation(s)"
        if self.every_failed:
            splits = f", {self.unclaimed} split(s) reported" if self.unclaimed else ""
            promise = f"only {', '.join(self.agreeing)} promise" if self.agreeing else "no protocol promises"
            return (
                f"every agent failed{splits} ({promise} agreement under {self.plan.fault}): no violation, not a success"
            )
        return "ok"


@dataclass
class ChaosResult:
    """Every run of a ``bite chaos`` invocation."""

    runs: list[RunResult] = field(default_factory=list)
    span_s: float | None = None  # how long the undisturbed mission ran (faults start within it)
    cap_s: float = 0.0  # the cap every fault's run had

    def table(self) -> str:
        """fault x invariant x runs x violations, with the seeds of failing runs."""
        lines = [f"{'fault':<15} {'invariant':<12} {'runs':>4} {'violations':>10}  failing seeds"]
        faults = list(dict.fromkeys(r.plan.fault for r in self.runs))
        for f in faults:
            runs = [r for r in self.runs if r.plan.fault == f]
            for inv in INVARIANTS:
                bad = [r for r in runs if any(v.invariant == inv for v in r.violations)]
                n = sum(1 for r in runs for v in r.violations if v.invariant == inv)
                seeds = ",".join(str(r.plan.seed) for r in bad) or "-"
                lines.append(f"{f:<15} {inv:<12} {len(runs):>4} {n:>10}  {seeds}")
        return "\n".join(lines)

    def figures(self) -> str:
        """Per fault: runs, median wall time, reaction times (first agent to give up), agents stranded, refusals."""
        lines = [
            f"{'fault':<15} {'runs':>4} {'median wall (s)':>15} {'reaction (s), min-max':>22} {'stranded':>8} "
            f"{'not applied':>11} {'all failed':>10}  refused"
        ]
        for f in dict.fromkeys(r.plan.fault for r in self.runs):
            runs = [r for r in self.runs if r.plan.fault == f]
            walls = sorted(r.wall_s for r in runs)
            react = sorted(r.detect_s for r in runs if r.detect_s is not None)
            n_react = f"{len(react)} run" + ("" if len(react) == 1 else "s")
            span = f"{react[0]:.2f}-{react[-1]:.2f} ({n_react})" if react else "-"
            refused: dict[str, int] = {}
            for r in runs:
                for k, n in r.rejected.items():
                    refused[k] = refused.get(k, 0) + n
            ref = ", ".join(f"{k} {n}" for k, n in sorted(refused.items())) or "-"
            stranded = sum(len(r.stranded) for r in runs)
            wall = walls[len(walls) // 2]
            unapplied = sum(1 for r in runs if r.not_applied)
            failed = sum(1 for r in runs if r.every_failed and not r.violations and not r.not_applied)
            lines.append(
                f"{f:<15} {len(runs):>4} {wall:>15.1f} {span:>22} {stranded:>8} {unapplied:>11} {failed:>10}  {ref}"
            )
        forged = [r for r in self.runs if r.denied]
        if forged:
            # in lab mode what never arrived was denied by the router's ACL; on a plain router nothing
            # denies: what never arrived, the forger's own session dropped (a flood outruns it)
            head = "denied by router" if all(r.lab for r in forged) else "never arrived"
            lines += ["", f"{'fault':<15} {'forged message class':<28} {'sent':>6} {head:>16}"]
            for f in dict.fromkeys(r.plan.fault for r in forged):
                sent: dict[str, int] = {}
                denied: dict[str, int] = {}
                for r in forged:
                    if r.plan.fault == f:
                        for k, n in r.sent.items():
                            sent[k] = sent.get(k, 0) + n
                            if k in r.denied:
                                denied[k] = denied.get(k, 0) + r.denied[k]
                for k in sorted(sent):
                    shown = str(denied[k]) if k in denied else "not witnessed"
                    lines.append(f"{f:<15} {k:<28} {sent[k]:>6} {shown:>16}")
        return "\n".join(lines)

    def to_json(self) -> bytes:
        """Every run's plan, outcome, figures and violations, as JSON."""
        return msgspec.json.format(msgspec.json.encode(self.runs), indent=1)

    @property
    def ok(self) -> bool:
        """True when every fault was applied and no run broke an invariant."""
        return not any(r.violations or r.not_applied for r in self.runs)


def run_lines(r: RunResult) -> list[str]:
    """How ``bite chaos`` reports one run as it finishes: its plan, outcome, wall time, reaction
    and refusals, then its first five violations."""
    mark = r.mark
    detect = f", reaction {r.detect_s:.2f} s" if r.detect_s is not None else ""
    refused = ", ".join(f"{k} {n}" for k, n in sorted(r.rejected.items()))
    refused = f", refused: {refused}" if refused else ""
    denied = ", ".join(f"{k} {n}" for k, n in sorted(r.denied.items()) if n)
    why = "denied by the router" if r.lab else "never arrived"
    refused += f", {why}: {denied}" if denied else ""
    refused += f", stranded within mission_timeout: {','.join(r.stranded)}" if r.stranded else ""
    lines = [f"  {r.plan.describe()}: {r.outcome}, {r.wall_s:.1f} s{detect}{refused}: {mark}"]
    return lines + [f"      {v.invariant}: {v.detail}" for v in r.violations[:5]]


def write_result(result: ChaosResult, folder: Path) -> None:
    """``table.txt`` (the table and the figures) and ``summary.json`` into ``folder``."""
    (folder / "table.txt").write_text(result.table() + "\n\n" + result.figures() + "\n")
    (folder / "summary.json").write_bytes(result.to_json())


def replay_command(
    spec: str, config: str | None, lab: bool, fault: str, seed: int, shape: Mapping[str, object], out: Path
) -> str:
    """The ``bite chaos`` command that runs one failing run again: its fault and seed, and every
    option that shapes a run (``shape``: driver, speed, link, cap, grace) as it was given."""
    words = ["bite chaos", spec, *(["--config", config] if config else []), *(["--lab"] if lab else [])]
    words += ["--faults", fault, "--runs", "1", "--seed", str(seed)]
    for name, value in shape.items():
        words += [f"--{name}", f"{value:g}" if isinstance(value, float) else str(value)]
    return " ".join([*words, "--out", str(out)])
