"""Simulated AIBOs on a random loopback block, with raw TCP helpers."""

from __future__ import annotations

import asyncio
import contextlib
import random
import struct
from collections.abc import AsyncIterator, Callable

from bite.robots import KinematicWorld
from bite.robots.aibo import PORTS, AiboDriver, SimAibo, marker_colors

_opened: list[asyncio.StreamWriter] = []


def block() -> str:
    """A random 127.x.y block, so tests never meet another listener."""
    return f"127.{random.randint(2, 250)}.{random.randint(2, 250)}"


@contextlib.asynccontextmanager
async def sim_world(
    *robots: str, speed: float = 10.0, flavor: str = "5.x", model: str = "ERS-7", startup_delay: float = 0.05
) -> AsyncIterator[tuple[KinematicWorld, dict[str, SimAibo]]]:
    """A running world with one SimAibo per robot (robot i on <block>.i)."""
    world = KinematicWorld(speed=speed)
    b = block()
    sims = {
        r: SimAibo(
            world,
            r,
            f"{b}.{i + 1}",
            flavor=flavor,
            model=model,
            startup_delay=startup_delay,
            pose=(0.0, 600.0 * i, 0.0),
            markers=marker_colors(robots, {}),
        )
        for i, r in enumerate(robots)
    }
    for s in sims.values():
        await s.start()
    async with asyncio.TaskGroup() as tg:
        ticker = tg.create_task(world.run())
        try:
            yield world, sims
        finally:
            ticker.cancel()
            while _opened:
                w = _opened.pop()
                w.close()
                with contextlib.suppress(ConnectionError, OSError):
                    await w.wait_closed()
            for s in sims.values():
                await s.close()


async def connect(host: str, port: int) -> tuple[asyncio.StreamReader, asyncio.StreamWriter]:
    """A raw TCP link to a simulator port, closed when the simulated world shuts down."""
    r, w = await asyncio.wait_for(asyncio.open_connection(host, port), 5)
    _opened.append(w)
    return r, w


async def select(host: str, name: str) -> tuple[asyncio.StreamReader, asyncio.StreamWriter]:
    """Connect to the Controller and !select a server; return the controller link."""
    r, w = await connect(host, PORTS.controller)
    w.write(f'!select "{name}"\n'.encode())
    await w.drain()
    return r, w


async def read_until(reader: asyncio.StreamReader, marker: bytes, within: float = 5.0) -> bytes:
    """Read until ``marker`` has been seen (bounded)."""
    data = b""
    async with asyncio.timeout(within):
        while marker not in data:
            chunk = await reader.read(4096)
            if not chunk:
                break
            data += chunk
    return data


def rec(c: bytes, v: float) -> bytes:
    return struct.pack("<cf", c, v)


async def until(pred: Callable[[], bool], within: float = 10.0) -> None:
    """Wait, bounded, for state that TCP traffic and the world's steps change (no event to wait on)."""
    async with asyncio.timeout(within):
        while not pred():  # noqa: ASYNC110 -- see docstring
            await asyncio.sleep(0.01)


async def world_time_passes(world: KinematicWorld, seconds: float) -> None:
    """Wait until ``seconds`` of world time have passed (bounded by 10 s of real time)."""
    end = world.t + seconds
    await until(lambda: world.t >= end)


async def connect_retry(host: str, port: int, within: float = 5.0) -> tuple[asyncio.StreamReader, asyncio.StreamWriter]:
    """Connect to a port that is about to listen again (a daemon after its client left)."""
    async with asyncio.timeout(within):
        while True:
            try:
                return await connect(host, port)
            except ConnectionRefusedError:
                await asyncio.sleep(0.01)


@contextlib.asynccontextmanager
async def driving(world: KinematicWorld, sim: SimAibo, **kw: object) -> AsyncIterator[AiboDriver]:
    """An adapter started against ``sim`` (at the world's speed), closed afterwards."""
    kw.setdefault("markers", sim.camera.colors)  # the adapter sees teammates through the camera
    d = AiboDriver(sim.robot, sim.host, speed=world.speed, **kw)  # type: ignore[arg-type]
    await d.start()
    try:
        yield d
    finally:
        await d.close()


class GuiListener:
    """Reads the Controller's stream as Tekkotsu's ControllerListener.connected() does (Java logic).

    Written from the Java source, independently of bite's simulator and adapter: one message type
    per line; ``refresh`` has a title, a count, then per item the submenu count, the hilight flag,
    the title, a description line count and that many lines after the first; ``Integer.parseInt``
    on a line that is not a number raises, as the Java client does (it then drops the connection).
    """

    def __init__(self, reader: asyncio.StreamReader) -> None:
        self.reader = reader
        self.titles: list[str] = ["Loading..."]
        self.menus: list[list[tuple[bool, bool, str, str]]] = [[]]
        self.hello = 0
        self.loaded: dict[str, tuple[str, int]] = {}
        self.closed: list[str] = []

    async def _line(self) -> str:
        raw = await asyncio.wait_for(self.reader.readline(), 5)
        if not raw:
            raise ConnectionError("the Controller closed the connection")
        return raw.decode("latin-1").removesuffix("\n")

    async def message(self) -> str:
        """Read one message, update the listener's state, return its type."""
        kind = await self._line()
        if kind == "push":
            self.menus.append([])
            self.titles.append("Loading...")
        elif kind == "pop":
            if len(self.menus) > 1:
                self.menus.pop()
                self.titles.pop()
        elif kind == "refresh":
            self.titles[-1] = await self._line()
            menu = self.menus[-1]
            menu.clear()
            for _ in range(int(await self._line())):
                subs = int(await self._line())
                sel = int(await self._line())
                title = await self._line()
                nlines = int(await self._line())
                desc = await self._line()
                for _ in range(nlines):
                    desc += "\n" + await self._line()
                menu.append((subs > 0, sel > 0, title, desc))
        elif kind == "hello":
            self.hello = int(await self._line())
        elif kind == "stack_dump":
            depth = int(await self._line())
            if len(self.menus) > depth:
                raise AssertionError("Bad stack_dump - more menus than titles!")
            self.titles = []
            while len(self.menus) < depth:
                self.menus.insert(0, [])
            for _ in range(depth):
                self.titles.append(await self._line())
        elif kind == "load":
            cls, name, port, _args = [await self._line() for _ in range(4)]
            if len(self.menus) > 1 and not any(sel for _, sel, _, _ in self.menus[-2]):
                # the Java client looks up the hilighted item of the menu below to remember who
                # launched the window; with none it indexes -1 and drops the connection
                raise AssertionError("load with no hilighted item in the launching menu")
            self.loaded[name] = (cls, int(port))
        elif kind == "close":
            name = await self._line()
            self.closed.append(name)
            self.loaded.pop(name, None)
        elif kind == "status":
            for _ in range(int(await self._line()) + 1):
                await self._line()
        elif kind not in ("goodbye", "reset"):
            raise AssertionError(f"ControllerListener - Invalid message type:{kind}")
        return kind

    async def until(self, kind: str, pred: Callable[[], bool] = lambda: True) -> None:
        """Read messages until one of type ``kind`` after which ``pred()`` holds (bounded)."""
        async with asyncio.timeout(5):
            while not (await self.message() == kind and pred()):
                pass

    def items(self) -> list[str]:
        """The titles of the menu on top."""
        return [title for _, _, title, _ in self.menus[-1]]
