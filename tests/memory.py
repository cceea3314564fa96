"""An in-memory ChannelFactory: the fast deterministic tier beside the real-Zenoh tests."""

from __future__ import annotations

import asyncio
from typing import Any

import msgspec

from bite.kernel import MembersChanged


class MemoryNet:
    """Shared by the robots of one test; delivers every message to every open channel of its instance."""

    def __init__(self, robots: list[str]) -> None:
        self.alive_set = set(robots)
        self.channels: dict[tuple[str, str], MemoryChannel] = {}
        self.pending: dict[tuple[str, str], list[Any]] = {}
        self.sent: list[Any] = []
        self._opened: dict[tuple[str, str], asyncio.Event] = {}

    def _open_event(self, robot: str, instance: str) -> asyncio.Event:
        return self._opened.setdefault((robot, instance), asyncio.Event())

    async def opened(self, robot: str, instance: str) -> None:
        """Wait until ``robot`` has opened a channel for ``instance``."""
        await self._open_event(robot, instance).wait()

    def factory(self, robot: str) -> MemoryFactory:
        return MemoryFactory(self, robot)

    def kill(self, robot: str) -> None:
        self.alive_set.discard(robot)
        for ch in self.channels.values():
            ch.queue.put_nowait(MembersChanged(frozenset(self.alive_set)))

    def deliver(self, instance: str, msg: Any, to: str | None = None) -> None:
        self.sent.append(msg)
        for robot in sorted(self.alive_set if to is None else self.alive_set & {to}):
            ch = self.channels.get((robot, instance))
            if ch is not None:
                ch.queue.put_nowait(msg)
            else:
                self.pending.setdefault((robot, instance), []).append(msg)


class MemoryFactory:
    def __init__(self, net: MemoryNet, robot: str) -> None:
        self.net = net
        self.robot = robot

    def open(self, subteam: str, instance: str) -> MemoryChannel:
        ch = MemoryChannel(self.net, self.robot, instance)
        self.net.channels[(self.robot, instance)] = ch
        self.net._open_event(self.robot, instance).set()
        for msg in self.net.pending.pop((self.robot, instance), []):
            ch.queue.put_nowait(msg)
        return ch


class MemoryChannel:
    def __init__(self, net: MemoryNet, me: str, instance: str) -> None:
        self.net = net
        self.me = me
        self.instance = instance
        self.queue: asyncio.Queue[Any] = asyncio.Queue()

    async def send(self, message: Any) -> None:
        if self.me in self.net.alive_set:
            msg = msgspec.structs.replace(message, sender=self.me, instance=self.instance)
            self.net.deliver(self.instance, msg)

    async def send_to(self, member: str, message: Any) -> None:
        if self.me in self.net.alive_set:
            msg = msgspec.structs.replace(message, sender=self.me, instance=self.instance)
            self.net.deliver(self.instance, msg, to=member)

    def expect(self, kind: type[Any], senders: set[str]) -> None:
        pass  # delivers at once anyway

    async def receive(self) -> Any:
        return await self.queue.get()

    def alive(self) -> frozenset[str]:
        return frozenset(self.net.alive_set)

    def close(self) -> None:
        self.net.channels.pop((self.me, self.instance), None)
