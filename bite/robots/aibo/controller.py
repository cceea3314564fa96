"""The adapter's side of Tekkotsu's Controller (10020): what the robot's menu and announcements say.

It reads the Controller's messages framed as ControllerGUI's ControllerListener reads them
(``load``, ``close``, ``refresh`` blocks with their description line counts, ``hello``,
``stack_dump``, ``status``, and the bare ``push``/``pop``/``reset``/``goodbye``) and keeps, per
server: whether it runs, whether a ``!select`` is awaiting its answer, and the port its ``load``
named. A TekkotsuMon refresh also tells the flavor (see docs/tekkotsu.md).
"""

from __future__ import annotations

import asyncio

import structlog

from .protocol import load_names, menu_names

__all__ = ["ControllerClient"]

_log = structlog.get_logger("bite.aibo")
DETECTABLE = ("5.x", "4.x")  # 2.4 shares 4.x's names; its WorldState format tells it apart


class ControllerClient:
    """What a Tekkotsu Controller has told the adapter about the flavor and the servers."""

    def __init__(self, robot: str, flavor: str | None, servers: tuple[str, ...]) -> None:
        self.robot = robot
        self.flavor = flavor
        self.running = dict.fromkeys(servers, False)  # as the robot last announced
        self.pending = dict.fromkeys(servers, False)  # a !select sent, its answer not yet seen
        self.changed = {s: asyncio.Event() for s in servers}  # a load, close or menu about the server
        self.ports: dict[str, int] = {}  # as the servers' load announcements gave them
        self.menu_seen = asyncio.Event()
        self.windows: dict[str, tuple[int, str] | None] = {}  # any window: (port, args) while loaded
        self._window_events: dict[str, asyncio.Event] = {}

    def window_changed(self, name: str) -> asyncio.Event:
        """An event set at the next ``load`` or ``close`` of window ``name`` (e.g. ``SegVisionGUI``)."""
        ev = self._window_events[name] = asyncio.Event()
        return ev

    def _window(self, name: str, value: tuple[int, str] | None) -> None:
        self.windows[name] = value
        ev = self._window_events.pop(name, None)
        if ev is not None:
            ev.set()

    def selects(self, server: str) -> list[bytes]:
        """The ``!select`` lines that switch ``server`` on (every flavor's name while the flavor is unknown)."""
        flavors = [self.flavor] if self.flavor else list(DETECTABLE)
        self.pending[server] = True
        return [f'!select "{item}"\n'.encode() for item in dict.fromkeys(menu_names(f)[server] for f in flavors)]

    async def read(self, reader: asyncio.StreamReader) -> None:
        """Read the Controller's messages until the link closes (a message that does not parse is logged)."""

        async def line() -> str:
            raw = await reader.readline()
            if not raw:
                raise ConnectionError("controller closed")
            return raw.decode("latin-1").rstrip("\n")

        while True:
            kind = await line()
            try:
                if kind == "load":
                    _cls, name, port, args = [await line() for _ in range(4)]
                    self._window(name, (int(port), args))
                    self.on_load(name, int(port))
                elif kind == "close":
                    name = await line()
                    self._window(name, None)
                    self.on_close(name)
                elif kind == "refresh":
                    title, items = await line(), []
                    for _ in range(int(await line())):
                        _subs, _hilit, item = await line(), await line(), await line()
                        for _ in range(int(await line()) + 1):
                            await line()  # the description and its extra lines
                        items.append(item)
                    self.on_menu(title, items)
                elif kind in ("hello", "stack_dump", "status"):
                    n = int(await line())
                    for _ in range(0 if kind == "hello" else n + (kind == "status")):
                        await line()
                # push, pop, reset, goodbye, refreshsketch*: nothing follows
            except ValueError:
                _log.warning("aibo_controller_unparsed", robot=self.robot, message=kind)

    def _server_named(self, name: str) -> str | None:
        return next((s for s in self.running if name in load_names(s)), None)

    def on_load(self, name: str, port: int) -> None:
        """A server started (``name`` is its window's, or an older simulator's menu name)."""
        server = self._server_named(name)
        if server is not None:
            self.ports[server] = port
            self._set(server, True)

    def on_close(self, name: str) -> None:
        """A server stopped."""
        server = self._server_named(name)
        if server is not None:
            self._set(server, False)

    def on_menu(self, title: str, items: list[str]) -> None:
        """A TekkotsuMon refresh: the item names tell the flavor, their ``#`` what runs."""
        if title != "TekkotsuMon":
            return
        shown = {(i[1:] if i[:1] in "#-" else i): i.startswith("#") for i in items}
        seen = next((f for f in DETECTABLE if menu_names(f)["walk"] in shown), None)
        if seen is not None and self.flavor not in (seen, None) and (self.flavor, seen) != ("2.4", "4.x"):
            _log.warning("aibo_flavor_mismatch", robot=self.robot, configured=self.flavor, menu=seen)
            self.flavor = seen  # the robot's own menu is the better witness
        self.flavor = self.flavor or seen
        for f in [self.flavor] if self.flavor else list(DETECTABLE):
            for server, item in menu_names(f).items():
                if server in self.running and item in shown and shown[item] != self.running[server]:
                    self._set(server, shown[item])
        self.menu_seen.set()

    def _set(self, server: str, running: bool) -> None:
        self.running[server], self.pending[server] = running, False
        self.changed[server].set()
