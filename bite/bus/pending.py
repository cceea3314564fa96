"""Messages that arrived before this robot opened their decision instance, bounded per sender.

A teammate may reach a decision point a moment before this robot does, so its messages are kept
until the instance opens. The store is bounded twice: each sender may hold at most
``per_sender`` messages (its own oldest goes first), and all senders together at most ``limit``
(the oldest message of the sender holding the most goes first). Senders that are not members
(``known`` says who is: robots whose liveliness token is present) share one allowance, so a
flood of messages for instances that do not exist, under one name or under many made-up ones,
evicts only the flooder's own messages, never a quiet teammate's.
"""

from __future__ import annotations

import collections
from collections.abc import Callable

from .messages import Message

__all__ = ["Pending"]

_STRANGERS = "\0strangers"  # the one allowance of every sender that is not a member


_Entry = tuple[int, str, Message]  # arrival number (unique), allowance, message


class Pending:
    """Early messages by instance, with per-sender and total bounds."""

    def __init__(self, limit: int = 4096, per_sender: int = 512, known: Callable[[str], bool] = lambda s: True) -> None:
        self.limit = limit
        self.per_sender = min(per_sender, limit)
        self.known = known
        self.evicted = 0
        self._by_instance: dict[str, list[_Entry]] = {}
        self._by_sender: dict[str, collections.deque[_Entry]] = {}  # by allowance, oldest first
        self._count = 0
        self._arrivals = 0

    def __len__(self) -> int:
        return self._count

    def add(self, msg: Message) -> None:
        """Keep ``msg`` until its instance opens (evicting as the bounds say)."""
        who = msg.sender if self.known(msg.sender) else _STRANGERS
        self._arrivals += 1
        entry = (self._arrivals, who, msg)
        self._by_instance.setdefault(msg.instance, []).append(entry)
        mine = self._by_sender.setdefault(who, collections.deque())
        mine.append(entry)
        self._count += 1
        if len(mine) > self.per_sender:
            self._evict(who)
        while self._count > self.limit:
            self._evict(max(self._by_sender, key=lambda s: len(self._by_sender[s])))

    def has(self, msg: Message) -> bool:
        """True when a message equal to ``msg`` is kept (a copy sent again after an outage)."""
        return any(kept == msg for _, _, kept in self._by_instance.get(msg.instance, ()))

    def take(self, instance: str) -> list[Message]:
        """The messages kept for ``instance``, in arrival order (removed from the store)."""
        entries = self._by_instance.pop(instance, [])
        for entry in entries:
            self._drop_from_sender(entry)
        self._count -= len(entries)
        return [msg for _, _, msg in entries]

    def _drop_from_sender(self, entry: _Entry) -> None:
        mine = self._by_sender[entry[1]]
        mine.remove(entry)  # usually near the front: its instance opened soon after it came
        if not mine:
            del self._by_sender[entry[1]]

    def _evict(self, who: str) -> None:
        old = self._by_sender[who][0]
        self._drop_from_sender(old)
        kept = self._by_instance[old[2].instance]
        kept.remove(old)
        if not kept:
            del self._by_instance[old[2].instance]
        self._count -= 1
        self.evicted += 1
