"""Interrupts: a team behavior preempted at once by what one member knows.

The paper's one exception to "every switch is agreed" (its §IV-B weakness): when a termination
protocol would make a robot that knows of an emergency wait, an :class:`~bite.kernel.graph.Interrupt`
on the team behavior lets the member whose own world model makes its condition true leave the
behavior at once, without the termination point. It tells the behavior's subteam with one
:class:`Alarm` (the behavior's path, numbered by the *epoch*: which entry of that behavior on this
path it preempts), and the subteam runs the interrupt's handler instead. A member that hears the
alarm switches on receipt. Every interaction in flight under the preempted behavior is cancelled
(the kernel's task is cancelled and the cancellation taken back), so nothing is committed half
way and the interrupt can never leave a split.

The kernel talks to the bus through an :class:`AlarmLink` (the bus's side sends alarms and
acknowledgements, and hands heard alarms to :meth:`~bite.kernel.control.Control.alarm`).

Which alarm wins: an alarm for an older entry of the behavior (a copy sent again after a
partition, after ``restart`` entered it anew) or for a behavior no longer on the stack is
ignored; of two that fire at once the outer behavior's wins, on every member, whatever order
they arrive in: the outer one pops the inner one (and its handler) off the stack, and the
inner one, arriving second, names a behavior that is no longer there.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

from .graph import Resume

__all__ = ["Alarm", "AlarmLink"]


@dataclass(frozen=True, slots=True)
class Alarm:
    """One interrupt of one entry of a team behavior, as the robot that detected it sent it."""

    path: tuple[str, ...]  # the interrupted behavior's path on the stack, root first
    epoch: int  # which entry of that behavior on that path (1 the first time it ran)
    rule: int  # the index of the interrupt among the behavior's interrupts
    handler: str  # the team behavior the subteam runs instead
    resume: Resume
    cause: str  # the robot whose own world model made the condition true
    detected_at: float  # wall-clock seconds (time.time()) when it did

    @property
    def behavior(self) -> str:
        """The interrupted behavior's name."""
        return self.path[-1]

    @property
    def instance(self) -> str:
        """The interrupt's instance id (the same on every member: the behavior's path)."""
        return f"{'.'.join(self.path)}~interrupt"


class AlarmLink(Protocol):
    """The kernel's side of alarms: implemented by the bus (or an in-memory fake in tests)."""

    def raise_alarm(self, alarm: Alarm, subteam: str, members: frozenset[str]) -> None:
        """This robot detected ``alarm``: tell ``subteam`` now (never waits)."""

    def switched(self, alarm: Alarm, subteam: str, at: float) -> None:
        """This robot left the interrupted behavior (run by ``subteam``) for the handler at
        wall-clock ``at`` (acknowledge an alarm heard from a teammate; record the preemption)."""
