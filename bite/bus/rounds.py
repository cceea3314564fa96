"""Rounds collected on zenoh's side: a round's messages reach the event loop together.

A protocol step that waits for one message of a type from each of several members (ballots to
a caller, every member's vote) tells its channel so (:meth:`Channel.expect`); the bus then opens
a :class:`Round` for that decision instance. The subscriber callback, on zenoh's thread, holds
each message of the round (recognised from its key alone: instance, step and sender chunks, so
nothing is decoded there) and hands the whole round to the loop once the last one is in: the
loop wakes once per round, not once per message.

Nothing is ever lost or stuck: a message that was already on its way to the loop when the round
opened is struck off it when the loop delivers it (:meth:`Rounds.passed`); a membership change
releases what a round holds (:meth:`Rounds.release`), and the protocol goes on message by
message; closing the channel drops the round. The interaction's timeout bounds the rest.
"""

from __future__ import annotations

import threading

from .bridge import Received

__all__ = ["Round", "Rounds"]


class Round:
    """One round of one instance: a ``step`` message from each of ``waiting`` (key chunks)."""

    __slots__ = ("held", "step", "waiting")

    def __init__(self, step: str, waiting: set[str]) -> None:
        self.step = step
        self.waiting = waiting
        self.held: list[Received] = []


class Rounds:
    """The open rounds of one bus, by instance chunk (shared by zenoh's thread and the loop)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.open: dict[str, Round] = {}  # empty when no round is open (read on every delivery)
        self.saved = 0  # messages that reached the loop with their round instead of on their own

    def __bool__(self) -> bool:
        return bool(self.open)

    def get(self, instance: str) -> Round | None:
        """The open round of ``instance`` (for tests and diagnostics)."""
        return self.open.get(instance)

    def expect(self, instance: str, rnd: Round) -> None:
        """Open ``rnd`` for ``instance`` (replacing any)."""
        with self._lock:
            self.open[instance] = rnd

    def sort(self, batch: list[Received]) -> list[Received]:
        """On zenoh's thread: hold the messages of open rounds; return what goes to the loop now."""
        if not self.open:
            return batch
        out: list[Received] = []
        with self._lock:
            for item in batch:
                parts = item[0].rsplit("/", 3)  # .../<instance>/<step>/<robot>
                rnd = self.open.get(parts[1]) if len(parts) == 4 else None
                if rnd is None or parts[2] != rnd.step or parts[3] not in rnd.waiting:
                    out.append(item)
                    continue
                rnd.waiting.discard(parts[3])
                rnd.held.append(item)
                if not rnd.waiting:
                    del self.open[parts[1]]
                    out += rnd.held
                    self.saved += len(rnd.held) - 1
        return out

    def passed(self, instance: str, step: str, sender: str) -> list[Received]:
        """A ``step`` message from ``sender`` reached the loop past the round (it was on its way
        when the round opened): strike it off; what the round holds if that completes it."""
        with self._lock:
            rnd = self.open.get(instance)
            if rnd is None or rnd.step != step:
                return []
            rnd.waiting.discard(sender)
            if rnd.waiting:
                return []
            del self.open[instance]
            return rnd.held

    def release(self, instance: str) -> list[Received]:
        """Close the round of ``instance``; what it held."""
        with self._lock:
            rnd = self.open.pop(instance, None)
        return rnd.held if rnd is not None else []
