"""Interrupts on the bus: the kernel's alarm link (:class:`~bite.kernel.AlarmLink`) over Zenoh.

The robot that detects an interrupt puts one :class:`~bite.bus.messages.AlarmMessage` under the
interrupted behavior's subteam (a step key: :meth:`~bite.bus.keyexpr.Keys.alarm`); every member
hears it on its bus and hands it to its kernel (:meth:`~bite.kernel.Control.alarm`), which
switches at once. A member that switched answers the detector alone with an
:class:`~bite.bus.messages.AlarmAck` (to its inbox: N - 1 messages, not N x (N - 1) at the
moment every member is switching), and keeps a copy addressed to the whole subteam in its
resend log without sending it: a teammate that comes back after a partition is sent the alarm
again by every member that switched, not only by a detector that may be gone, and switches then
(an alarm for an entry it already left is ignored by its kernel, by its epoch). An ack carries the
alarm's content, so it tells a member that missed the alarm as the alarm would.

The bound: every live member switches within one delivery of the first alarm. When
``ack_timeout`` has passed, the detector sends the alarm once more to the subteam and records
each member that did not acknowledge (``unacked``, logged ``alarm_unacked``); such a member is
either still cut off (then its liveliness token lapses within the lease and the team handles it
as a lost member, by the spec's ``on_member_lost``) or hears the second copy.

Every switch this robot made is recorded as a :class:`~bite.bus.messages.Preemption` (wall-clock
times) for the run's outputs.
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import structlog

from ..errors import BiteError
from ..kernel import Alarm, Resume
from .messages import AlarmAck, AlarmMessage, Preemption

if TYPE_CHECKING:
    from .bus import Bus

__all__ = ["Alarms"]

_log = structlog.get_logger("bite.bus")


@dataclass
class _Raised:
    """An alarm this robot sent, waiting for its acknowledgements."""

    message: AlarmMessage
    key: str
    members: frozenset[str]
    acked: set[str] = field(default_factory=set)


class Alarms:
    """Sends this robot's alarms and acks, hands teammates' to the kernel, tracks acknowledgements."""

    def __init__(
        self, bus: Bus, *, ack_timeout: float = 0.5, alive: Callable[[], frozenset[str]] | None = None
    ) -> None:
        self.bus = bus
        self.me = bus.robot
        self.ack_timeout = ack_timeout
        self._alive = alive or bus.alive
        self.deliver: Callable[[Alarm], None] | None = None  # the kernel's Control.alarm, set once it is built
        self.preemptions: list[Preemption] = []
        self.unacked: list[str] = []
        self._raised: dict[tuple[str, int], _Raised] = {}
        self._members: dict[tuple[str, int], list[str]] = {}  # each alarm's subteam, as its detector knew it
        self._heard_at: dict[tuple[str, int], float] = {}  # when each alarm first reached this loop
        self._timers: list[asyncio.TimerHandle] = []

    # -- the kernel's AlarmLink -----------------------------------------------------------------

    def raise_alarm(self, alarm: Alarm, subteam: str, members: frozenset[str]) -> None:
        """Put the alarm now; check the acknowledgements after ``ack_timeout``."""
        msg = _message(AlarmMessage, alarm, self.me, sorted(members))
        self._members[(alarm.instance, alarm.epoch)] = msg.members
        key = self.bus.keys.alarm(subteam, alarm.instance, self.me)
        self.bus.publish(key, msg, remote=True, tag="alarm", express=True)
        raised = self._raised[(alarm.instance, alarm.epoch)] = _Raised(msg, key, members)
        loop = asyncio.get_running_loop()
        self._timers.append(loop.call_later(self.ack_timeout, self._check, raised))

    def switched(self, alarm: Alarm, subteam: str, at: float) -> None:
        """Record the switch; acknowledge to the subteam an alarm a teammate raised."""
        self.preemptions.append(
            Preemption(
                behavior=alarm.behavior,
                handler=alarm.handler,
                cause_robot=alarm.cause,
                detected_at=alarm.detected_at,
                switched_at=at,
                members=self._members.get((alarm.instance, alarm.epoch), []),
                heard_at=self._heard_at.get((alarm.instance, alarm.epoch), alarm.detected_at),
            )
        )
        if alarm.cause != self.me:
            ack = _message(AlarmAck, alarm, self.me, self._members.get((alarm.instance, alarm.epoch), []))
            keys = self.bus.keys
            to = keys.inbox(subteam, alarm.cause, alarm.instance, "ack", self.me)
            self.bus.publish(to, ack, remote=True, keep=False, tag="alarm_ack", express=True)
            # for a teammate that comes back after a partition: the alarm, told again by this member
            self.bus.sent_log.add(keys.alarm(subteam, alarm.instance, self.me, ack=True), self.bus.codec.encode(ack))

    # -- from the bus ---------------------------------------------------------------------------

    def heard(self, msg: AlarmMessage) -> None:
        """A teammate's alarm or ack (on the loop): note the ack, hand the alarm to the kernel."""
        key = (msg.instance, msg.epoch)
        self._heard_at.setdefault(key, time.time())
        if msg.members:
            self._members.setdefault(key, list(msg.members))
        if isinstance(msg, AlarmAck):
            raised = self._raised.get(key)
            if raised is not None:
                raised.acked.add(msg.sender)
        if self.deliver is not None and msg.cause != self.me:
            self.deliver(
                Alarm(
                    tuple(msg.path),
                    msg.epoch,
                    msg.rule,
                    msg.handler,
                    _resume(msg.resume),
                    msg.cause,
                    msg.detected_at,
                )
            )

    def close(self) -> None:
        """Cancel the acknowledgement checks still due."""
        for t in self._timers:
            t.cancel()
        self._timers.clear()

    def _check(self, raised: _Raised) -> None:
        missing = sorted((raised.members & self._alive()) - raised.acked - {self.me})
        if not missing:
            return
        behavior = raised.message.path[-1]
        self.unacked += [f"{behavior}: {r}" for r in missing]
        _log.warning("alarm_unacked", behavior=behavior, missing=missing, after_s=self.ack_timeout)
        try:
            self.bus.publish(raised.key, raised.message, remote=True, keep=False, tag="alarm")
        except BiteError as exc:  # the bus closed meanwhile: the lease decides
            _log.warning("alarm_resend_failed", error=str(exc))


def _resume(text: str) -> Resume:
    return text if text in ("next", "restart", "abort") else "abort"  # type: ignore[return-value]


def _message(cls: type[AlarmMessage], alarm: Alarm, me: str, members: list[str]) -> AlarmMessage:
    return cls(
        members=members,
        sender=me,
        instance=alarm.instance,
        path=list(alarm.path),
        epoch=alarm.epoch,
        rule=alarm.rule,
        handler=alarm.handler,
        resume=alarm.resume,
        cause=alarm.cause,
        detected_at=alarm.detected_at,
    )
