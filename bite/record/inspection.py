"""What a recording says about its mission: decisions and agreement, message counts, timing.

:func:`inspect_recording` reads a recording once and returns an :class:`Inspection`:

- every decision instance: its point, kind, protocol, subteam and members, what each member
  committed (and how long it took it), whether all members reported and committed the same
  result (``agreed``), and whether a fallback ran;
- every robot: its last status and error, how many decisions it committed, the coordination
  messages it sent by type, and the final stats it published;
- the coordination messages by type (protocol messages and informs: what the agents' own
  ``by_kind`` counters count), the states, memberships and fact changes;
- timing: the span of the recording and of the mission (first robot running to last robot
  finished), and per decision the slowest member's time.

:func:`format_inspection` renders it for a terminal, :meth:`Inspection.to_json` for ``--json``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import msgspec

from ..bus import AlarmAck, AlarmMessage, Commits, DecisionRecord, RobotState, Stats
from .channels import tag_of
from .reader import Recording

__all__ = ["DecisionSummary", "Inspection", "RobotSummary", "format_inspection", "inspect_recording"]

FINAL = ("done", "failed", "stopped")


@dataclass
class DecisionSummary:
    """One decision instance as its members committed it."""

    instance: str
    point: str
    kind: str
    protocol: str
    subteam: str
    members: list[str]
    started: float  # wall-clock seconds, the earliest member's
    results: dict[str, str] = field(default_factory=dict)  # robot -> committed result
    outcomes: dict[str, str] = field(default_factory=dict)  # robot -> ok | fallback reason
    ms: dict[str, float] = field(default_factory=dict)  # robot -> time it spent

    @property
    def complete(self) -> bool:
        """Every member reported a result."""
        return set(self.members) <= set(self.results)

    @property
    def agreed(self) -> bool:
        """Every member reported, and all committed the same result."""
        return self.complete and len(set(self.results.values())) == 1

    @property
    def fallback(self) -> bool:
        """Some member's protocol fell back."""
        return any(o != "ok" for o in self.outcomes.values())

    @property
    def slowest_ms(self) -> float:
        """The longest time a member spent in it."""
        return max(self.ms.values(), default=0.0)

    def to_json(self) -> dict[str, Any]:
        """A JSON-ready dict."""
        return {
            "instance": self.instance,
            "point": self.point,
            "kind": self.kind,
            "protocol": self.protocol,
            "subteam": self.subteam,
            "members": self.members,
            "started": self.started,
            "results": self.results,
            "outcomes": self.outcomes,
            "ms": self.ms,
            "complete": self.complete,
            "agreed": self.agreed,
            "fallback": self.fallback,
        }


@dataclass
class RobotSummary:
    """One robot over the recording."""

    robot: str
    status: str = ""
    error: str = ""
    decisions: int = 0
    sent: dict[str, int] = field(default_factory=dict)  # coordination messages by type
    stats: Stats | None = None  # the final stats it published, if any
    seq: int = field(default=0, repr=False)  # of the newest state taken

    def to_json(self) -> dict[str, Any]:
        """A JSON-ready dict."""
        return {
            "robot": self.robot,
            "status": self.status,
            "error": self.error,
            "decisions": self.decisions,
            "sent": dict(sorted(self.sent.items())),
            "stats": msgspec.to_builtins(self.stats) if self.stats is not None else None,
        }


@dataclass
class InterruptSummary:
    """One interrupt as the recording saw it: the alarm and every member's acknowledgement."""

    behavior: str
    epoch: int
    handler: str
    cause: str
    detected_at: float  # wall-clock at the detector
    alarm_at: float | None = None  # when the recorder saw the alarm (None: only acks were seen)
    acks: dict[str, float] = field(default_factory=dict)  # member -> when the recorder saw its ack

    def to_json(self) -> dict[str, Any]:
        """A JSON-ready dict."""
        return {
            "behavior": self.behavior,
            "epoch": self.epoch,
            "handler": self.handler,
            "cause_robot": self.cause,
            "detected_at": self.detected_at,
            "alarm_at": self.alarm_at,
            "acks": dict(sorted(self.acks.items())),
        }


@dataclass
class Inspection:
    """The summary of one recording."""

    path: str
    mission: str
    robots: dict[str, RobotSummary]
    decisions: list[DecisionSummary]
    messages: dict[str, int]  # coordination messages by type
    states: int = 0
    memberships: list[tuple[float, str, str]] = field(default_factory=list)  # (t, robot, joined|left)
    facts: int = 0
    first: float = 0.0
    last: float = 0.0
    mission_start: float | None = None
    mission_end: float | None = None
    skipped: int = 0
    truncated: bool = False
    undecoded: dict[str, int] = field(default_factory=dict)  # protocol messages by tag, counted but not read
    interrupts: list[InterruptSummary] = field(default_factory=list)

    @property
    def span_s(self) -> float:
        """Seconds between the first and the last event recorded."""
        return max(0.0, self.last - self.first)

    @property
    def mission_s(self) -> float | None:
        """Seconds from the first robot running to the last robot finished (None if not seen)."""
        if self.mission_start is None or self.mission_end is None:
            return None
        return max(0.0, self.mission_end - self.mission_start)

    def to_json(self) -> dict[str, Any]:
        """A JSON-ready dict (``bite inspect --json``)."""
        return {
            "path": self.path,
            "mission": self.mission,
            "span_s": round(self.span_s, 3),
            "mission_s": None if self.mission_s is None else round(self.mission_s, 3),
            "robots": [r.to_json() for r in self.robots.values()],
            "decisions": [d.to_json() for d in self.decisions],
            "agreed": sum(d.agreed for d in self.decisions),
            "messages": dict(sorted(self.messages.items())),
            "states": self.states,
            "memberships": [{"t": t, "robot": r, "event": e} for t, r, e in self.memberships],
            "facts": self.facts,
            "interrupts": [i.to_json() for i in self.interrupts],
            "skipped": self.skipped,
            "undecoded": dict(sorted(self.undecoded.items())),
            "truncated": self.truncated,
        }


def inspect_recording(path: str | Path) -> Inspection:
    """Read the recording at ``path`` and summarize it (:class:`~bite.errors.RecordError` if it is not one).

    A user protocol's messages are decoded when its module was imported before (load the spec,
    as the agents do); otherwise they are counted by tag all the same, in ``messages`` and in
    ``undecoded``, so the counts agree with what the agents sent."""
    with Recording(path) as rec:
        out = Inspection(str(path), rec.mission, {}, [], {})
        by_instance: dict[str, DecisionSummary] = {}
        alarms: dict[tuple[str, int], InterruptSummary] = {}
        first = True
        for ev in rec.events():
            if first:
                out.first, first = ev.t, False
            out.last = ev.t
            robot = out.robots.setdefault(ev.robot, RobotSummary(ev.robot)) if ev.robot else None
            msg = ev.message
            if msg is None:
                out.memberships.append((ev.t, ev.robot, ev.kind))
            elif isinstance(msg, RobotState):
                out.states += 1
                if robot is not None:
                    _state(out, robot, msg, ev.t)
            elif isinstance(msg, DecisionRecord):
                if robot is not None:
                    robot.decisions += 1
                _decision(by_instance, msg)
            elif isinstance(msg, Commits):
                pass  # monitoring traffic (commits for the next member of a ring): not the team's messages
            else:
                if isinstance(msg, AlarmMessage):
                    _alarm(alarms, msg, ev.t)
                tag = tag_of(type(msg))
                out.messages[tag] = out.messages.get(tag, 0) + 1
                if robot is not None:
                    robot.sent[tag] = robot.sent.get(tag, 0) + 1
        out.facts = sum(1 for _ in rec.facts())
        out.skipped, out.truncated = rec.skipped, rec.truncated
        for sender, tags in rec.undecoded.items():  # counted as the agents counted them, by tag
            robot = out.robots.setdefault(sender, RobotSummary(sender))
            for tag, n in tags.items():
                out.messages[tag] = out.messages.get(tag, 0) + n
                out.undecoded[tag] = out.undecoded.get(tag, 0) + n
                robot.sent[tag] = robot.sent.get(tag, 0) + n
    out.robots = dict(sorted(out.robots.items()))
    out.decisions = sorted(by_instance.values(), key=lambda d: d.started)
    out.interrupts = sorted(alarms.values(), key=lambda i: i.detected_at)
    return out


def _alarm(alarms: dict[tuple[str, int], InterruptSummary], msg: AlarmMessage, t: float) -> None:
    key = (msg.instance, msg.epoch)
    i = alarms.get(key)
    if i is None:
        behavior = msg.path[-1] if msg.path else "?"
        i = alarms[key] = InterruptSummary(behavior, msg.epoch, msg.handler, msg.cause, msg.detected_at)
    if isinstance(msg, AlarmAck):
        i.acks.setdefault(msg.sender, t)
    elif i.alarm_at is None:
        i.alarm_at = t


def _state(out: Inspection, robot: RobotSummary, msg: RobotState, t: float) -> None:
    if msg.seq and msg.seq < robot.seq:
        return  # an older state that arrived late: a final one travels at high priority, the rest low
    robot.seq = msg.seq
    robot.status, robot.error = msg.status, msg.error
    if msg.stats is not None:
        robot.stats = msg.stats
    if msg.status == "running" and out.mission_start is None:
        out.mission_start = t
    if msg.status in FINAL:
        out.mission_end = t if out.mission_end is None else max(out.mission_end, t)


def _decision(by_instance: dict[str, DecisionSummary], msg: DecisionRecord) -> None:
    d = by_instance.get(msg.instance)
    if d is None:
        d = DecisionSummary(
            msg.instance, msg.point, msg.kind, msg.protocol, msg.subteam, list(msg.members), msg.started
        )
        by_instance[msg.instance] = d
    d.started = min(d.started, msg.started)
    d.results[msg.sender] = msg.result
    d.outcomes[msg.sender] = msg.outcome
    d.ms[msg.sender] = msg.ms


def format_inspection(ins: Inspection) -> str:
    """The inspection as text for a terminal."""
    lines = []
    mission = f"mission {ins.mission_s:.2f} s" if ins.mission_s is not None else "mission start or end not recorded"
    lines.append(
        f"{ins.path}: mission {ins.mission or '?'}, {len(ins.robots)} robots, {ins.span_s:.2f} s recorded, {mission}"
    )
    if ins.truncated:
        lines.append("  (the file ends early: its writer did not close it; read up to the last whole chunk)")
    if ins.skipped:
        lines.append(f"  ({ins.skipped} messages of unknown types skipped)")
    lines.append("")
    lines.append("robots")
    for r in ins.robots.values():
        sent = sum(r.sent.values())
        err = f"  {r.error}" if r.error else ""
        what, said = ("decision" if r.decisions == 1 else "decisions"), ("message" if sent == 1 else "messages")
        lines.append(f"  {r.robot:<10} {r.status or '-':<8} {r.decisions:>3} {what:<9} {sent:>5} {said} sent{err}")
    agreed = sum(d.agreed for d in ins.decisions)
    lines.append("")
    lines.append(f"decisions ({len(ins.decisions)}, {agreed} agreed)")
    width = max((len(d.instance) for d in ins.decisions), default=8)
    header = f"  {'at s':>7}  {'instance':<{width}} {'point':<12} {'protocol':<8} {'agreed':<6} {'ms':>8}  committed"
    lines.append(header)
    for d in ins.decisions:
        at = d.started - ins.first if ins.first else 0.0
        if d.agreed:
            committed = f"all: {next(iter(d.results.values()))}"
        else:
            committed = "; ".join(f"{r}: {v}" for r, v in sorted(d.results.items()))
            missing = sorted(set(d.members) - set(d.results))
            if missing:
                committed += f"; no report from {', '.join(missing)}"
        if d.fallback:
            committed += (
                "  (fallback: " + ", ".join(f"{r} {o}" for r, o in sorted(d.outcomes.items()) if o != "ok") + ")"
            )
        yes = "yes" if d.agreed else "no"
        row = f"  {at:>7.2f}  {d.instance:<{width}} {d.point:<12} {d.protocol:<8} {yes:<6} {d.slowest_ms:>8.1f}"
        lines.append(f"{row}  {committed}")
    lines.append("")
    if ins.interrupts:
        lines.append(f"interrupts ({len(ins.interrupts)})")
        for i in ins.interrupts:
            at = i.detected_at - ins.first if ins.first else 0.0
            acks = ", ".join(f"{r} +{(t - i.detected_at) * 1000:.1f} ms" for r, t in sorted(i.acks.items()))
            lines.append(
                f"  {at:>7.2f}  {i.behavior} (entry {i.epoch}) -> {i.handler}, seen by {i.cause}; "
                f"acks: {acks or 'none'}"
            )
        lines.append("")
    total = sum(ins.messages.values())
    lines.append(f"coordination messages by type ({total})")
    for tag, n in sorted(ins.messages.items()):
        note = "  (not decoded: a protocol this process did not import; give --spec)" if tag in ins.undecoded else ""
        lines.append(f"  {tag:<16} {n:>6}{note}")
    joined = sum(1 for _, _, e in ins.memberships if e == "joined")
    lines.append("")
    lines.append(
        f"also: {ins.states} states, {len(ins.memberships)} membership changes ({joined} joined, "
        f"{len(ins.memberships) - joined} left), {ins.facts} fact changes"
    )
    return "\n".join(lines)
