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


class Pending:
    """Early messages by instance, with per-sender and total bounds."""

    def __init__(self, limit: int = 4096, per_sender: int = 512, known: Callable[[str], bool] = lambda s: True) -> None:
        self.limit = limit
        self.per_sender = min(per_sender, limit)
        self.known = known
        self.evicted = 0
        self._by_instance: dict[str, list[Message]] = {}
        self._by_sender: dict[str, collections.deque[Message]] = {}
        self._count = 0

    def __len__(self) -> int:
        return self._count

    def add(self, msg: Message) -> None:
        """Keep ``msg`` until its instance opens (evicting as the bounds say)."""
        self._by_instance.setdefault(msg.instance, []).append(msg)
        who = self._bucket(msg.sender)
        mine = self._by_sender.setdefault(who, collections.deque())
        mine.append(msg)
        self._count += 1
        if len(mine) > self.per_sender:
            self._evict(who)
        while self._count > self.limit:
            self._evict(max(self._by_sender, key=lambda s: len(self._by_sender[s])))

    def has(self, msg: Message) -> bool:
        """True when a message equal to ``msg`` is kept (a copy sent again after an outage)."""
        return msg in self._by_instance.get(msg.instance, ())

    def take(self, instance: str) -> list[Message]:
        """The messages kept for ``instance``, in arrival order (removed from the store)."""
        msgs = self._by_instance.pop(instance, [])
        for msg in msgs:
            who = next(b for b in (msg.sender, _STRANGERS) if b in self._by_sender and msg in self._by_sender[b])
            mine = self._by_sender[who]
            mine.remove(msg)  # a message taken is usually near the front: its instance opened soon
            if not mine:
                del self._by_sender[who]
        self._count -= len(msgs)
        return msgs

    def _bucket(self, sender: str) -> str:
        return sender if self.known(sender) else _STRANGERS

    def _evict(self, sender: str) -> None:
        mine = self._by_sender[sender]
        old = mine.popleft()
        if not mine:
            del self._by_sender[sender]
        kept = self._by_instance[old.instance]
        kept.remove(old)
        if not kept:
            del self._by_instance[old.instance]
        self._count -= 1
        self.evicted += 1
