"""What this robot sent lately, to send again to teammates that were out of reach.

Zenoh delivers reliably while a link is up, but replays nothing after a reconnection: a message
put while the router was down, or while a teammate (or this robot) was cut off, is gone. So the
bus keeps the coordination messages it sent in the last ``keep_s`` seconds (at most ``limit``
of them: decisions, informs, decision records and final states; not the periodic states) and,
when a teammate's liveliness token comes back after vanishing, puts again everything it sent
since shortly before the token vanished (``margin``: a cut-off link is noticed only after the
lease, and what was sent in between may be lost too). When this robot was the one cut off, every
teammate's token comes back at once and the same happens.

A copy sent again carries the attachment :data:`RESENT`; the receiver drops a copy whose payload
it already has for that instance (an original is never dropped), so a resend is harmless to those
that did not need it. Informs carry their sender's sequence number (and the mark when sent again,
see :class:`InformOrder`), so an old inform sent again never overrides a newer fact.

The bound: a teammate out of reach for longer than ``keep_s`` (60 s by default, well past the
default router-outage ride-through of 10 s) may still miss messages; nothing is kept forever.
"""

from __future__ import annotations

import collections
import math
import time
from collections.abc import Callable, Mapping
from typing import NamedTuple, TypeVar

V = TypeVar("V")

__all__ = ["RESENT", "InformOrder", "Sent", "SentLog", "seq_bytes", "seq_of"]

RESENT = b"R"
_GROUPS = 1024  # groups remembered before those not put under within keep_s are forgotten


class Sent(NamedTuple):
    """One put, as it can be made again."""

    at: float  # monotonic seconds
    key: str
    data: bytes
    high: bool  # high priority (reliable, blocking) or low
    attachment: bytes | None


class SentLog:
    """A bounded, time-limited log of this robot's puts.

    ``group_of`` names the group of a key (for the bus: the subteam part of a team key, what a new
    member of that subteam asks for, :mod:`bite.bus.replay`); the log remembers when it last put
    under each group, so that a question about a group it put nothing under lately is answered
    without reading the log (``skipped``), and one about a group it did reads back from the newest
    put only as far as asked.
    """

    def __init__(
        self,
        keep_s: float = 60.0,
        limit: int = 4096,
        clock: Callable[[], float] = time.monotonic,
        group_of: Callable[[str], str] | None = None,
    ) -> None:
        self.keep_s = keep_s
        self.clock = clock
        self._log: collections.deque[Sent] = collections.deque(maxlen=limit)
        self._group_of = group_of
        self._last: dict[str, float] = {}  # group -> when something was last put under it
        self.skipped = 0  # questions about a group answered without reading the log

    def __len__(self) -> int:
        return len(self._log)

    def add(self, key: str, data: bytes, *, high: bool = True, attachment: bytes | None = None) -> None:
        """Remember one put (the oldest goes when the log is full)."""
        at = self.clock()
        self._log.append(Sent(at, key, data, high, attachment))
        if self._group_of is not None:
            group = self._group_of(key)
            if group:
                self._last[group] = at
                if len(self._last) > _GROUPS:  # forget the groups nothing was put under within keep_s
                    horizon = at - self.keep_s
                    self._last = {g: t for g, t in self._last.items() if t >= horizon}

    def since(self, t: float, group: str | None = None) -> list[Sent]:
        """What was put at or after monotonic time ``t`` (forgetting what is older than ``keep_s``);
        with ``group``, only what may be under it: nothing at all when nothing was put under it since
        ``t``, else what was put since ``t`` (the caller tells the keys apart)."""
        if group is not None and self._last.get(group, -math.inf) < t:
            self.skipped += 1
            return []
        horizon = self.clock() - self.keep_s
        while self._log and self._log[0].at < horizon:
            self._log.popleft()
        if group is None:
            return [s for s in self._log if s.at >= t]
        out = []
        for s in reversed(self._log):  # newest first: the log is in the order of the clock
            if s.at < t:
                break
            out.append(s)
        out.reverse()
        return out


def seq_bytes(seq: int, *, resent: bool = False) -> bytes:
    """An inform's sequence number as its attachment (marked when it is a copy sent again)."""
    return seq.to_bytes(8, "little") + (RESENT if resent else b"")


def seq_of(attachment: bytes | None) -> tuple[int | None, bool]:
    """The sequence number an inform's attachment carries (None: none, or not one of ours), and
    whether it is a copy sent again."""
    if attachment is None or len(attachment) not in (8, 9):
        return None, False
    return int.from_bytes(attachment[:8], "little"), attachment[8:] == RESENT


class InformOrder:
    """Per sender and fact, the sequence number of the value last taken, so an inform sent again
    after an outage changes only the facts no newer inform from that sender has set.

    An original inform is always taken, as it comes (a forged number on a plain router can then
    only hold back copies sent again, never a robot's live informs).
    """

    def __init__(self, limit: int = 16384) -> None:
        self._last: collections.OrderedDict[tuple[str, str], int] = collections.OrderedDict()
        self._limit = limit
        self.stale = 0  # facts of copies dropped: already taken, or a newer value was

    def fresh(self, sender: str, seq: int | None, facts: Mapping[str, V], *, resent: bool = False) -> dict[str, V]:
        """The facts of an inform numbered ``seq`` to take: all of an original, and of a copy
        sent again those newer than what was taken from ``sender``."""
        if seq is None:  # not one of ours (an older agent, a forger): taken as it comes
            return dict(facts)
        out: dict[str, V] = {}
        for name, value in facts.items():
            k = (sender, name)
            last = self._last.get(k)
            if resent and last is not None and last >= seq:
                self.stale += 1
                continue
            if last is None or seq > last:
                self._last[k] = seq
                self._last.move_to_end(k)
            out[name] = value
        while len(self._last) > self._limit:
            self._last.popitem(last=False)
        return out
