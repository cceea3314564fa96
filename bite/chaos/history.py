"""One chaos run's history: what every robot committed, who came and went, how each agent ended.

The runner fills a :class:`History` from a :class:`~bite.bus.tap.Tap` on the router (every
:class:`~bite.bus.messages.DecisionRecord`, every liveliness change, every robot's states), from
the nemesis's notes (what was injected when) and from the agents' processes (exit code and the
report each wrote). Times are wall-clock seconds (``time.time()``), as the records carry them.
:meth:`History.to_json` writes all of it, so a run's check can be re-made from its file.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import msgspec

from ..bus.messages import DecisionRecord, Preemption, RobotState
from ..bus.tap import Event

__all__ = ["AgentEnd", "History", "Note"]


class Note(msgspec.Struct, frozen=True, kw_only=True):
    """Something the harness did or saw (a fault started, a process was started or killed)."""

    t: float
    event: str
    detail: dict[str, Any] = {}


class AgentEnd(msgspec.Struct, frozen=True, kw_only=True):
    """How one agent process ended."""

    robot: str
    process: str  # "a", or "a#dup" for a duplicate
    exit_code: int | None  # None: still running at the cap (then killed)
    status: str  # from its report: done | failed | stopped
    error: str = ""
    traceback: str = ""
    ended: float = 0.0  # wall-clock time the harness saw it exit
    hung: bool = False
    dropped: int = 0  # messages it dropped as invalid (its Stats.dropped)
    rejected: dict[str, int] = {}  # messages it refused, by class (from its log's message_dropped)
    preemptions: list[Preemption] = []  # interrupts it switched on (its report's stats; bite.chaos.interrupts)


class Liveness(msgspec.Struct, frozen=True, kw_only=True):
    """A liveliness token appeared (``joined``) or went away (``left``)."""

    t: float
    robot: str
    kind: str


@dataclass
class History:
    """Everything one run recorded."""

    fault: str
    seed: int
    robots: list[str]
    started: float = 0.0  # the first ``running`` state
    decisions: list[DecisionRecord] = field(default_factory=list)
    decision_times: list[float] = field(default_factory=list)  # arrival at the tap
    liveness: list[Liveness] = field(default_factory=list)
    finals: dict[str, RobotState] = field(default_factory=dict)  # the last state seen per robot
    notes: list[Note] = field(default_factory=list)
    ends: list[AgentEnd] = field(default_factory=list)
    tap_malformed: int = 0
    tap_overflow: int = 0
    forged: dict[str, int] = field(default_factory=dict)  # "<forger>:<class>" -> sent
    reached: dict[str, int] = field(default_factory=dict)  # "<forger>:<class>" -> seen on the router
    lab: bool = False  # the run's router had mutual TLS and the lab ACL

    def record(self, event: Event) -> None:
        """Take one event from the tap."""
        if event.kind in ("joined", "left"):
            self.liveness.append(Liveness(t=event.t, robot=event.robot, kind=event.kind))
            return
        msg = event.message
        if isinstance(msg, DecisionRecord):
            if msg in self.decisions[-64:]:
                return  # a copy sent again after an outage (bite/bus/resend.py): already recorded
            self.decisions.append(msg)
            self.decision_times.append(event.t)
        elif isinstance(msg, RobotState):
            if msg.status == "running" and not self.started:
                self.started = event.t
            self.finals[event.robot] = msg

    def note(self, t: float, event: str, **detail: Any) -> None:
        """Record a harness event."""
        self.notes.append(Note(t=t, event=event, detail=detail))

    def noted(self, event: str) -> list[Note]:
        """The harness notes called ``event``."""
        return [n for n in self.notes if n.event == event]

    def strangers_joined(self) -> list[str]:
        """Robot ids outside the team whose liveliness token the tap saw (a forged token got through)."""
        return sorted({lv.robot for lv in self.liveness if lv.kind == "joined" and lv.robot not in self.robots})

    def denied(self) -> dict[str, int]:
        """Forged messages that never reached the team (sent minus seen by the witness), by forger and class.

        Classes the witness cannot see (a token under a real robot's id) are left out.
        """
        from .witness import UNWITNESSED

        return {
            k: n - self.reached.get(k, 0) for k, n in self.forged.items() if k.rpartition(":")[2] not in UNWITNESSED
        }

    def by_instance(self) -> dict[str, list[DecisionRecord]]:
        """Decision records grouped by instance, in arrival order."""
        out: dict[str, list[DecisionRecord]] = {}
        for d in self.decisions:
            out.setdefault(d.instance, []).append(d)
        return out

    def to_json(self) -> bytes:
        """The whole history as JSON."""
        body = {
            "fault": self.fault,
            "seed": self.seed,
            "robots": self.robots,
            "started": self.started,
            "decisions": self.decisions,
            "decision_times": self.decision_times,
            "liveness": self.liveness,
            "finals": self.finals,
            "notes": self.notes,
            "ends": self.ends,
            "tap_malformed": self.tap_malformed,
            "tap_overflow": self.tap_overflow,
            "forged": self.forged,
            "reached": self.reached,
            "lab": self.lab,
        }
        return msgspec.json.format(msgspec.json.encode(body), indent=1)

    def write(self, path: Path) -> None:
        """Write :meth:`to_json` to ``path``."""
        path.write_bytes(self.to_json())

    @classmethod
    def read(cls, path: Path) -> History:
        """A history written by :meth:`write` (to check a past run again)."""
        raw = msgspec.json.decode(path.read_bytes(), type=_Stored)
        return cls(**{f: getattr(raw, f) for f in raw.__struct_fields__})


class _Stored(msgspec.Struct):
    """The file form of a :class:`History`."""

    fault: str
    seed: int
    robots: list[str]
    started: float
    decisions: list[DecisionRecord]
    decision_times: list[float]
    liveness: list[Liveness]
    finals: dict[str, RobotState]
    notes: list[Note]
    ends: list[AgentEnd]
    tap_malformed: int
    tap_overflow: int
    forged: dict[str, int]
    reached: dict[str, int] = {}
    lab: bool = False
