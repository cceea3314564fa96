"""What the monitor knows about a mission, folded from the events a tap (or a recording) yields.

:class:`MonitorState` keeps, per robot, its status, stack, current interaction, pose and path and
whether its liveliness token is up; per decision instance, its protocol, point, subteam and
members, every protocol message exchanged (who sent what, when) and each member's committed
result, from which it says whether the members agreed; and a timeline of stack changes,
decisions and membership. Everything is bounded: paths are thinned when they grow past their
cap, message lists and the timeline drop their oldest entries. :meth:`snapshot` is the JSON the
page draws.
"""

from __future__ import annotations

import collections
import json
from dataclasses import dataclass, field
from typing import Any

import msgspec

from ..bus import AlarmAck, AlarmMessage, Commits, DecisionRecord, Event, Inform, Keys, Message, RobotState
from ..spec import Team

__all__ = ["DecisionView", "MonitorState", "RobotView"]

MIN_STEP_MM = 10.0  # a path point is kept when the robot moved at least this far
_HIDDEN = {"sender", "instance"}


@dataclass
class RobotView:
    """One robot as the page shows it."""

    id: str
    color: str | None = None
    status: str = "unknown"
    stack: list[str] = field(default_factory=list)
    interaction: str = ""
    pose: list[float] = field(default_factory=list)
    path: list[list[float]] = field(default_factory=list)
    alive: bool | None = None
    error: str = ""
    seq: int = -1
    informs: int = 0
    facts: dict[str, Any] = field(default_factory=dict)
    sent: int = 0  # protocol messages seen from this robot


@dataclass
class DecisionView:
    """One decision instance: what was said and what each member committed."""

    instance: str
    first: float
    point: str = ""
    kind: str = ""
    protocol: str = ""
    subteam: str = ""
    members: list[str] = field(default_factory=list)
    started: float = 0.0
    messages: collections.deque[dict[str, Any]] = field(default_factory=lambda: collections.deque(maxlen=200))
    total_messages: int = 0
    results: dict[str, dict[str, Any]] = field(default_factory=dict)

    @property
    def finished(self) -> bool:
        """True once every member (or, with no member list, someone) committed a result."""
        if not self.results:
            return False
        return set(self.members) <= set(self.results)

    @property
    def agreed(self) -> bool | None:
        """Whether every member committed the same result (None while it runs)."""
        if not self.finished:
            return None
        return len({r["result"] for r in self.results.values()}) == 1

    def as_json(self) -> dict[str, Any]:
        """The decision as the page reads it."""
        return {
            "instance": self.instance,
            "point": self.point,
            "kind": self.kind,
            "protocol": self.protocol,
            "subteam": self.subteam,
            "members": self.members,
            "started": self.started or self.first,
            "finished": self.finished,
            "agreed": self.agreed,
            "fallback": any(r["fallback"] for r in self.results.values()),
            "results": self.results,
            "messages": list(self.messages),
            "total_messages": self.total_messages,
        }


def _summary(msg: Message, limit: int = 160) -> str:
    body = {k: v for k, v in msgspec.to_builtins(msg).items() if k not in _HIDDEN and k != "t"}
    text = json.dumps(body, separators=(",", ":"), sort_keys=True)
    return text if len(text) <= limit else text[: limit - 1] + "…"


class MonitorState:
    """Folds :class:`~bite.bus.Event` s into the page's view of one mission."""

    def __init__(
        self,
        team: Team | None = None,
        mission: str | None = None,
        *,
        path_points: int = 2000,
        timeline: int = 1000,
        decisions: int = 500,
    ) -> None:
        self.mission = mission or (team.spec.mission if team else "")
        self.configuration = team.configuration if team else None
        self.keys = Keys(self.mission)
        self.version = 0
        self.t0: float | None = None
        self.last: float | None = None
        self.ended = False
        self.path_points = path_points
        self.decision_cap = decisions
        self.robots: dict[str, RobotView] = {}
        self.decisions: dict[str, DecisionView] = {}
        self.timeline: collections.deque[dict[str, Any]] = collections.deque(maxlen=timeline)
        self.membership: collections.deque[dict[str, Any]] = collections.deque(maxlen=timeline)
        self.totals = {"events": 0, "messages": 0, "informs": 0, "states": 0, "decisions": 0}
        if team is not None:
            for r in team.spec.robots:
                self.robots[r.id] = RobotView(r.id, r.color)

    def robot(self, rid: str) -> RobotView:
        """The view of ``rid`` (created on first sight: robots the spec did not name show too)."""
        view = self.robots.get(rid)
        if view is None:
            view = self.robots[rid] = RobotView(rid)
        return view

    def apply(self, ev: Event) -> None:
        """Fold one event in."""
        self.version += 1
        self.totals["events"] += 1
        if self.t0 is None:
            self.t0 = ev.t
        self.last = ev.t
        if ev.kind in ("joined", "left"):
            self._membership(ev)
        elif isinstance(ev.message, RobotState):
            self._state(ev.t, ev.message)
        elif isinstance(ev.message, DecisionRecord):
            self._decision(ev.t, ev.message)
        elif isinstance(ev.message, Inform):
            self.totals["informs"] += 1
            view = self.robot(ev.message.sender)
            view.informs += 1
            view.facts.update(ev.message.facts)
        elif isinstance(ev.message, AlarmMessage):
            self._interrupt(ev.t, ev.message)
        elif isinstance(ev.message, Commits):
            pass  # what a member tells the next of a ring to compare: its decision records say it too
        elif ev.message is not None:
            self._protocol(ev)

    def _interrupt(self, t: float, m: AlarmMessage) -> None:
        """An interrupt's alarm, or a member's ack of it, on the timeline."""
        self.totals["messages"] += 1
        behavior = m.path[-1] if m.path else "?"
        if isinstance(m, AlarmAck):
            lag = (t - m.detected_at) * 1000
            text = f"switched from {behavior} to {m.handler} on {m.cause}'s alarm (+{lag:.1f} ms)"
        else:
            text = f"interrupt: {behavior} (entry {m.epoch}) -> {m.handler}, seen here"
        self._note(t, m.sender, "interrupt", text, behavior=behavior, handler=m.handler, cause=m.cause)

    def _note(self, t: float, robot: str, kind: str, text: str, **extra: Any) -> None:
        self.timeline.append({"t": t, "robot": robot, "kind": kind, "text": text, **extra})

    def _membership(self, ev: Event) -> None:
        view = self.robot(ev.robot)
        view.alive = ev.kind == "joined"
        self.membership.append({"t": ev.t, "robot": ev.robot, "kind": ev.kind})
        self._note(ev.t, ev.robot, ev.kind, "joined the team" if view.alive else "left the team (token gone)")

    def _state(self, t: float, s: RobotState) -> None:
        self.totals["states"] += 1
        view = self.robot(s.sender)
        if s.seq and s.seq < view.seq:
            return  # an older state overtaken by a newer one
        view.seq = s.seq
        if s.stack != view.stack and s.stack:
            self._note(t, s.sender, "stack", " > ".join(s.stack), stack=list(s.stack))
        if s.status != view.status:
            if view.status != "unknown" or s.status not in ("joining", "running"):
                self._note(t, s.sender, "status", s.status + (f": {s.error}" if s.error else ""))
        view.status, view.stack, view.interaction, view.error = s.status, list(s.stack), s.interaction, s.error
        if len(s.pose) == 3:
            view.pose = [round(v, 4) for v in s.pose]
            self._extend(view, s.pose[0], s.pose[1])

    def _extend(self, view: RobotView, x: float, y: float) -> None:
        if view.path:
            px, py = view.path[-1]
            if (x - px) ** 2 + (y - py) ** 2 < MIN_STEP_MM**2:
                return
        view.path.append([round(x, 1), round(y, 1)])
        if len(view.path) > self.path_points:  # thin out evenly, keeping both ends
            view.path = [*view.path[:-1:2], view.path[-1]]

    def _instance(self, instance: str, t: float) -> DecisionView:
        d = self.decisions.get(instance)
        if d is None:
            d = self.decisions[instance] = DecisionView(instance, t)
            if len(self.decisions) > self.decision_cap:
                oldest = next((k for k, v in self.decisions.items() if v.finished), next(iter(self.decisions)))
                del self.decisions[oldest]
        return d

    def _decision(self, t: float, r: DecisionRecord) -> None:
        d = self._instance(r.instance, t)
        seen = d.results.get(r.sender)
        if seen is not None and seen["result"] == r.result and seen["ms"] == r.ms:
            return  # the same record sent again after an outage (bite/bus/resend.py)
        self.totals["decisions"] += 1
        was = d.finished
        d.point, d.kind, d.protocol, d.subteam = r.point, r.kind, r.protocol, r.subteam
        d.members = sorted(set(d.members) | set(r.members))
        d.started = min(d.started, r.started) if d.started and r.started else (r.started or d.started)
        d.results[r.sender] = {
            "result": r.result,
            "outcome": r.outcome,
            "fallback": r.fallback,
            "ms": r.ms,
            "t": t,
        }
        if d.finished and not was:
            verdict = "agreed" if d.agreed else "DISAGREED"
            results = sorted({v["result"] for v in d.results.values()})
            text = f"{d.kind} at {d.point} by {d.protocol}: {' | '.join(results)} ({verdict})"
            self._note(t, r.sender, "decision", text, instance=d.instance, agreed=d.agreed)

    def _protocol(self, ev: Event) -> None:
        assert ev.message is not None
        msg = ev.message
        self.totals["messages"] += 1
        parsed = self.keys.parse_team(ev.key)
        instance = msg.instance or (parsed.instance if parsed else "")
        if not instance:
            return
        d = self._instance(instance, ev.t)
        if parsed is not None and not d.subteam:
            d.subteam = parsed.subteam
        d.total_messages += 1
        tag = msg.__struct_config__.tag
        d.messages.append(
            {
                "t": ev.t,
                "from": msg.sender,
                "step": parsed.step if parsed else "",
                "type": tag if isinstance(tag, str) else type(msg).__name__,
                "body": _summary(msg),
            }
        )
        self.robot(msg.sender).sent += 1

    def snapshot(self, timeline: int = 300) -> dict[str, Any]:
        """The whole view as JSON-ready data (the newest ``timeline`` entries of the timeline)."""
        items = list(self.timeline)[-timeline:]
        return {
            "mission": self.mission,
            "configuration": self.configuration,
            "version": self.version,
            "t0": self.t0,
            "last": self.last,
            "ended": self.ended,
            "totals": dict(self.totals),
            "robots": [
                {
                    "id": v.id,
                    "color": v.color,
                    "status": v.status,
                    "stack": v.stack,
                    "interaction": v.interaction,
                    "pose": v.pose,
                    "path": v.path,
                    "alive": v.alive,
                    "error": v.error,
                    "informs": v.informs,
                    "sent": v.sent,
                    "facts": v.facts,
                }
                for v in self.robots.values()
            ],
            "decisions": [d.as_json() for d in sorted(self.decisions.values(), key=lambda d: d.started or d.first)],
            "timeline": items,
            "membership": list(self.membership),
        }
