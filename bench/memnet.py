"""An in-memory channel factory for the kernel's cost bench: no bus, no zenoh, no telemetry.

Every robot of one :class:`MemoryNet` runs on this process's event loop; a message sent on an
instance is handed at once to each alive robot's open channel of that instance, or held until
that robot opens it. It measures what the kernel and the protocols' steps cost, nothing else.
"""

from __future__ import annotations

import asyncio
from collections import deque
from typing import Any

import msgspec

from bite.kernel import MembersChanged

__all__ = ["MemoryChannel", "MemoryFactory", "MemoryNet"]

QUEUE_SIZE = 1024


class MemoryNet:
    """The robots of one bench run and their open channels, by (robot, instance)."""

    def __init__(self, robots: list[str]) -> None:
        self.alive_set = set(robots)
        self._alive = frozenset(robots)
        self.channels: dict[tuple[str, str], MemoryChannel] = {}
        self.pending: dict[tuple[str, str], list[Any]] = {}

    def factory(self, robot: str) -> MemoryFactory:
        """The channel factory of ``robot``."""
        return MemoryFactory(self, robot)

    def alive(self) -> frozenset[str]:
        """Who is alive (everyone, unless :meth:`kill` removed someone)."""
        return self._alive

    def kill(self, robot: str) -> None:
        """``robot`` leaves: every open channel hears of it."""
        self.alive_set.discard(robot)
        self._alive = frozenset(self.alive_set)
        for ch in self.channels.values():
            ch.put(MembersChanged(self._alive))

    def deliver(self, instance: str, msg: Any, to: str | None = None) -> None:
        """Hand ``msg`` to every alive robot's channel of ``instance`` (or to ``to`` alone)."""
        for robot in sorted(self.alive_set if to is None else self.alive_set & {to}):
            ch = self.channels.get((robot, instance))
            if ch is not None:
                ch.put(msg)
            else:
                self.pending.setdefault((robot, instance), []).append(msg)


class MemoryFactory:
    """Opens ``robot``'s channels on a :class:`MemoryNet`."""

    def __init__(self, net: MemoryNet, robot: str) -> None:
        self.net = net
        self.robot = robot

    def open(self, subteam: str, instance: str) -> MemoryChannel:
        """A channel for ``instance``, with what was sent on it before it opened."""
        ch = MemoryChannel(self.net, self.robot, instance)
        self.net.channels[(self.robot, instance)] = ch
        for msg in self.net.pending.pop((self.robot, instance), []):
            ch.put(msg)
        return ch


class MemoryChannel:
    """One robot's messages of one instance, held as the bus's channels hold them: a bounded
    deque and the one receiver's future."""

    def __init__(self, net: MemoryNet, me: str, instance: str) -> None:
        self.net = net
        self.me = me
        self.instance = instance
        self._items: deque[Any] = deque()
        self._waiter: asyncio.Future[None] | None = None

    def put(self, item: Any) -> None:
        """Hand ``item`` over (an overflow is a bug of the bench: a run never holds many)."""
        if len(self._items) >= QUEUE_SIZE:
            raise OverflowError(f"{self.me} holds {QUEUE_SIZE} messages of {self.instance}")
        self._items.append(item)
        waiter = self._waiter
        if waiter is not None and not waiter.done():
            waiter.set_result(None)

    async def send(self, message: Any) -> None:
        """Stamp ``message`` with sender and instance and deliver it to every member."""
        if self.me in self.net.alive_set:
            msg = msgspec.structs.replace(message, sender=self.me, instance=self.instance)
            self.net.deliver(self.instance, msg)

    async def send_to(self, member: str, message: Any) -> None:
        """Deliver ``message`` to ``member`` alone."""
        if self.me in self.net.alive_set:
            msg = msgspec.structs.replace(message, sender=self.me, instance=self.instance)
            self.net.deliver(self.instance, msg, to=member)

    def expect(self, kind: type[Any], senders: set[str]) -> None:
        """Ignored: messages are delivered at once anyway."""

    async def receive(self) -> Any:
        """The next message of this instance."""
        items = self._items
        while not items:
            waiter = self._waiter = asyncio.get_running_loop().create_future()
            try:
                await waiter
            finally:
                self._waiter = None
        return items.popleft()

    def alive(self) -> frozenset[str]:
        """Who is alive."""
        return self.net.alive()

    def close(self) -> None:
        """Stop receiving."""
        self.net.channels.pop((self.me, self.instance), None)
