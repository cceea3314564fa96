"""A decision instance's messages on the bus: the kernel's Channel, as the bus implements it.

:class:`BusChannel` is what :meth:`Bus.open <bite.bus.Bus.open>` returns for one decision
instance: sends go out under keys made once per message type and recipient, what the bus
delivers waits in a bounded deque for the one receiver, and :meth:`BusChannel.expect` opens a
round (:mod:`bite.bus.rounds`) so the loop wakes once when a whole round is in.
"""

from __future__ import annotations

import asyncio
import collections
from typing import TYPE_CHECKING, Any

import msgspec

from ..errors import ClosedError
from .keyexpr import chunk
from .messages import Message
from .rounds import Round

if TYPE_CHECKING:
    from .bus import Bus

__all__ = ["BusChannel", "message_tag"]

_TAGS: dict[type[Message], tuple[str, str]] = {}


def message_tag(cls: type[Message]) -> tuple[str, str]:
    """A message class's tag and its key chunk (looked up once per class, not per message)."""
    t = _TAGS.get(cls)
    if t is None:
        tag = str(cls.__struct_config__.tag)
        t = _TAGS[cls] = (tag, chunk(tag))
    return t


class BusChannel:
    """The messages of one decision instance (implements the kernel's Channel).

    Keys are made once per message type and recipient (from the scheme's templates), not per send.
    What is delivered waits in a bounded deque (beyond ``capacity`` it is dropped and counted as
    overflow); the one receiver awaits a future that the first delivery after it started waiting
    completes, lighter than an ``asyncio.Queue`` per decision instance.
    """

    def __init__(self, bus: Bus, subteam: str, instance: str, capacity: int) -> None:
        self._bus = bus
        self.subteam = subteam
        self.instance = instance
        self.me = bus.robot
        self.ichunk = chunk(instance)
        self._items: collections.deque[Any] = collections.deque()  # delivered, not yet received
        self._capacity = capacity
        self._waiter: asyncio.Future[None] | None = None  # the receiver waiting for the next item
        self._keys: dict[tuple[str, str], str] = {}  # (recipient or "", tag) -> key
        self.seen: set[tuple[str, str]] = set()  # (tag, sender) delivered so far
        self.digests: set[int] = set()  # payloads delivered so far, to drop a copy sent again
        self.closed = False

    def deliver(self, item: Any, tag: str = "") -> None:
        """Queue ``item`` for the receiver; ``tag``: a message's, when the caller has it at hand."""
        if tag:
            self.seen.add((tag, item.sender))
        elif isinstance(item, Message):
            self.seen.add((message_tag(type(item))[0], item.sender))
        if len(self._items) >= self._capacity:
            self._bus.counters.overflow += 1
            return
        self._items.append(item)
        waiter = self._waiter
        if waiter is not None and not waiter.done():  # the first item of a batch wakes the receiver
            waiter.set_result(None)

    def deliver_all(self, msgs: list[Message], pairs: list[tuple[str, str]]) -> None:
        """Queue messages of one run (``pairs``: their tags and senders), room checked by the caller."""
        self.seen.update(pairs)
        self._items.extend(msgs)
        waiter = self._waiter
        if waiter is not None and not waiter.done():
            waiter.set_result(None)

    def _key(self, to: str, tag: str) -> str:
        key = self._keys.get((to, tag))
        if key is None:
            keys = self._bus.keys
            if to:
                key = keys.inbox(self.subteam, to, self.instance, tag, self.me)
            else:
                key = keys.step(self.subteam, self.instance, tag, self.me)
            self._keys[(to, tag)] = key
        return key

    async def send(self, message: Message) -> None:
        self._send("", message)

    async def send_to(self, member: str, message: Message) -> None:
        self._send(member, message)

    def _send(self, to: str, message: Message) -> None:
        if self.closed:
            raise ClosedError(f"channel {self.instance} is closed")
        if message.sender != self.me or message.instance != self.instance:
            message = msgspec.structs.replace(message, sender=self.me, instance=self.instance)
        tag, step = message_tag(type(message))
        self._bus.publish(self._key(to, tag), message, remote=True, tag=tag)
        if not to or to == self.me:  # our own copy never goes round zenoh: straight into the queue
            self._bus.loopback(self, message, tag, step)

    def expect(self, kind: type[Message], senders: set[str]) -> None:
        """The next receives wait for one ``kind`` message from each of ``senders``: collect them
        on zenoh's side and wake the loop once, when all are in (or membership changes)."""
        if self.closed:
            return
        bus = self._bus
        if bus.at_home(senders):  # no round: and one an earlier step left open would only hold things up
            if bus.rounds.open:
                held = bus.rounds.release(self.ichunk)
                if held:
                    bus.on_team(held)
            return
        tag, step = message_tag(kind)
        waiting = {s for s in senders if (tag, s) not in self.seen}
        if len(waiting) > 1:
            self._bus.rounds.expect(self.ichunk, Round(step, {chunk(s) for s in waiting}))

    async def receive(self) -> Any:
        """The next item in delivery order (a message or MembersChanged); waits while there is none.

        What is already delivered is returned without a wake-up of the loop: a round handed over
        whole costs the receiver one wake, however many messages it holds.
        """
        items = self._items
        while not items:
            waiter = self._waiter = asyncio.get_running_loop().create_future()
            try:
                await waiter
            finally:
                self._waiter = None
        return items.popleft()

    def queued(self) -> tuple[Any, ...]:
        """What is delivered but not received yet (for tests and diagnostics)."""
        return tuple(self._items)

    def alive(self) -> frozenset[str]:
        return self._bus.membership.alive()

    def close(self) -> None:
        if not self.closed:
            self.closed = True
            self._bus.channel_closed(self.instance)
