"""Interrupts under chaos: the "switch" invariant, and a nemesis that kills the detector.

- **switch** (checked in every run): for every interrupt some robot recorded (its report's
  ``stats.preemptions``, or its last state's when it wrote no report), every member of the
  interrupted behavior's subteam (the alarm names them) whose agent ended ``done`` switched, and
  within the bound: the detector's own ``detected_at`` plus ``settings.alarm_ack_timeout`` plus
  a grace for the clocks of one machine and a loaded scheduler. A member the nemesis killed is
  not expected to switch; a member that did not end ``done`` is judged by the other invariants.
- **kill-detector** (a fault): the nemesis waits until the tap on the router sees the first
  interrupt's alarm, then SIGKILLs the robot that sent it: the alarm has left it, so every other
  member must still switch (the switch invariant) and the team go on without it (the lease).
  On a spec without interrupts, or a run in which none fires, the fault is noted as not applied.
"""

from __future__ import annotations

import asyncio
from typing import Protocol

from ..bus.messages import AlarmAck, AlarmMessage, Preemption
from ..bus.tap import Event
from ..spec import Team
from .checker import Violation
from .history import History

__all__ = ["GRACE_S", "KILL_DETECTOR", "DetectorKiller", "check_switches"]

KILL_DETECTOR = "kill-detector"
GRACE_S = 0.5  # clocks of one machine, a loaded scheduler: never the protocol's own bound


class _Killer(Protocol):
    def kill(self, robot: str) -> None: ...
    def note(self, event: str, **detail: object) -> None: ...


class DetectorKiller:
    """Kills the robot whose alarm the tap sees first (once per run)."""

    def __init__(self, team: Team) -> None:
        self.armed = any(b.interrupts for b in team.graph.behaviors.values())
        self._seen: asyncio.Future[str] | None = None

    def seen(self, event: Event) -> None:
        """The runner's tap hook: every event, on the loop."""
        msg = event.message
        if isinstance(msg, AlarmMessage) and not isinstance(msg, AlarmAck):
            if self._seen is None:
                self._seen = asyncio.get_running_loop().create_future()
            if not self._seen.done():
                self._seen.set_result(msg.sender)

    async def run(self, cluster: _Killer, within: float) -> None:
        """Wait (at most ``within`` s) for the first alarm, then kill its sender."""
        if not self.armed:
            cluster.note("fault_not_applied", fault=KILL_DETECTOR, reason="the spec has no interrupts")
            return
        if self._seen is None:
            self._seen = asyncio.get_running_loop().create_future()
        try:
            async with asyncio.timeout(within):
                robot = await self._seen
        except TimeoutError:
            cluster.note("fault_not_applied", fault=KILL_DETECTOR, reason=f"no interrupt fired within {within:g} s")
            return
        cluster.kill(robot)
        cluster.note("killed_detector", robot=robot)


def check_switches(history: History, team: Team) -> list[Violation]:
    """The switch invariant over ``history`` (see the module's docstring)."""
    bound = team.spec.settings.alarm_ack_timeout + GRACE_S
    done = {e.robot for e in history.ends if e.status == "done" and not e.process.endswith("#dup")}
    killed = {str(n.detail.get("process", "")) for n in history.noted("killed")}
    interrupts: dict[tuple[str, str, float], tuple[list[str], dict[str, float]]] = {}
    lived: dict[str, list[Preemption]] = {}
    for robot, state in history.finals.items():
        if state.stats is not None:
            lived[robot] = list(state.stats.preemptions)
    for end in history.ends:
        if not end.process.endswith("#dup") and (end.preemptions or end.robot not in lived):
            lived[end.robot] = list(end.preemptions)  # its own report, newer than any state the tap saw
    for robot, preemptions in lived.items():
        for p in preemptions:
            members, switched = interrupts.setdefault((p.behavior, p.cause_robot, p.detected_at), (p.members, {}))
            switched[robot] = p.switched_at
            members[:] = sorted(set(members) | set(p.members))
    out = []
    for (behavior, cause, detected), (members, switched) in sorted(interrupts.items(), key=lambda kv: kv[0][2]):
        for robot in members:
            if robot in killed or robot not in done:
                continue
            at = switched.get(robot)
            if at is None:
                out.append(Violation("switch", f"{robot} never switched on {cause}'s interrupt of {behavior}"))
            elif at - detected > bound:
                lag = at - detected
                out.append(
                    Violation("switch", f"{robot} switched {lag:.3f} s after {cause} saw {behavior}'s interrupt")
                )
    return out
