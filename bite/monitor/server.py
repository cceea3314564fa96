"""The monitor's web server (aiohttp): the page, its assets, the graph, and a live websocket.

Routes: ``/`` the page, ``/static/*`` its script and styles (served from the package: the page
needs no internet), ``/graph.svg`` the team's behavior graph (404 without a spec),
``/state.json`` the current snapshot, and ``/ws`` a websocket that sends the snapshot on connect
and again whenever it changed, at most every ``interval`` seconds, so a busy mission costs each
browser a few messages a second. :func:`serve_monitor` feeds a :class:`MonitorState` from any
async iterator of :class:`~bite.bus.Event` (a live :class:`~bite.bus.Tap`, or a recording being
replayed) and serves it until cancelled.
"""

from __future__ import annotations

import asyncio
import json
import re
import weakref
from collections.abc import AsyncIterable, AsyncIterator, Callable
from pathlib import Path

import structlog
from aiohttp import WSMsgType, web

from ..bus import BusConfig, Event, Tap
from ..errors import MonitorError, PeerLostError
from ..spec import Team
from .state import MonitorState

__all__ = ["MAX_CLIENTS", "MonitorError", "MonitorServer", "serve_monitor", "tap_events"]

STATIC = Path(__file__).resolve().parent / "static"
MAX_CLIENTS = 32
_log = structlog.get_logger("bite.monitor")


class MonitorServer:
    """Serves one :class:`MonitorState` over HTTP and websockets (``start`` then ``close``)."""

    def __init__(
        self, state: MonitorState, svg: str | None, host: str = "127.0.0.1", port: int = 0, interval: float = 0.25
    ) -> None:
        self.state = state
        self.svg = svg
        self.host = host
        self.port = port
        self.interval = interval
        self.url = ""
        self._runner: web.AppRunner | None = None
        self._changed = asyncio.Event()
        self._clients: weakref.WeakSet[web.WebSocketResponse] = weakref.WeakSet()
        self._cache: tuple[int, str] = (-1, "")

    def changed(self) -> None:
        """The state changed: wake every client's sender (each then sends once, throttled)."""
        event, self._changed = self._changed, asyncio.Event()
        event.set()

    def snapshot_text(self) -> str:
        """The snapshot as JSON text, computed once per state version."""
        if self._cache[0] != self.state.version:
            self._cache = (self.state.version, json.dumps(self.state.snapshot(), separators=(",", ":")))
        return self._cache[1]

    def app(self) -> web.Application:
        """The aiohttp application."""
        app = web.Application()
        app.router.add_get("/", self._index)
        app.router.add_get("/graph.svg", self._graph)
        app.router.add_get("/state.json", self._state)
        app.router.add_get("/ws", self._ws)
        app.router.add_static("/static/", STATIC, show_index=False)
        app.on_shutdown.append(self._close_clients)
        return app

    async def start(self) -> str:
        """Listen; return the page's URL. :class:`MonitorError` if the address cannot be bound."""
        self._runner = web.AppRunner(self.app(), access_log=None, shutdown_timeout=2.0)
        await self._runner.setup()
        site = web.TCPSite(self._runner, self.host, self.port)
        try:
            await site.start()
        except OSError as exc:
            await self._runner.cleanup()
            self._runner = None
            raise MonitorError(f"the monitor cannot listen on {self.host}:{self.port}: {exc.strerror or exc}") from None
        host, port = self._runner.addresses[0][:2]
        self.url = f"http://{'127.0.0.1' if host == '0.0.0.0' else host}:{port}/"
        _log.info("monitor_listening", url=self.url)
        return self.url

    async def close(self) -> None:
        """Close every websocket and stop listening (idempotent)."""
        if self._runner is not None:
            runner, self._runner = self._runner, None
            await runner.cleanup()

    async def _close_clients(self, _app: web.Application) -> None:
        for ws in list(self._clients):
            await ws.close(code=1001, message=b"monitor stopping")

    async def _index(self, _request: web.Request) -> web.FileResponse:
        return web.FileResponse(STATIC / "index.html")

    async def _graph(self, _request: web.Request) -> web.Response:
        if self.svg is None:
            raise web.HTTPNotFound(text="no spec: start the monitor with --spec to see the behavior graph")
        return web.Response(text=self.svg, content_type="image/svg+xml")

    async def _state(self, _request: web.Request) -> web.Response:
        return web.Response(text=self.snapshot_text(), content_type="application/json")

    async def _ws(self, request: web.Request) -> web.WebSocketResponse:
        if len(self._clients) >= MAX_CLIENTS:
            raise web.HTTPServiceUnavailable(text=f"the monitor serves at most {MAX_CLIENTS} pages at once")
        ws = web.WebSocketResponse(heartbeat=10.0)
        await ws.prepare(request)
        self._clients.add(ws)
        async with asyncio.TaskGroup() as tg:
            sender = tg.create_task(self._send(ws))
            async for msg in ws:  # the page sends nothing; reading lets close frames through
                if msg.type == WSMsgType.ERROR:
                    break
            sender.cancel()
        return ws

    async def _send(self, ws: web.WebSocketResponse) -> None:
        sent = -1
        while not ws.closed:
            if self.state.version == sent:
                await self._changed.wait()
                continue
            sent = self.state.version
            try:
                await ws.send_str(self.snapshot_text())
            except ConnectionError:
                return
            await asyncio.sleep(self.interval)  # a rate limit, not a synchronisation


async def tap_events(mission: str, config: BusConfig, wait: float = 15.0) -> AsyncIterator[Event]:
    """Every event of ``mission`` seen by a read-only :class:`~bite.bus.Tap` (until cancelled).

    The router may come up after the monitor (``bite run --monitor`` starts both): opening is
    retried for ``wait`` seconds, then the last :class:`~bite.errors.PeerLostError` is raised.
    """
    loop = asyncio.get_running_loop()
    deadline = loop.time() + wait
    while True:
        tap = Tap(mission, config)
        try:
            await tap.start()
            break
        except PeerLostError as exc:
            await tap.close()
            if loop.time() >= deadline:
                where = ", ".join(config.connect) or config.config_file or "(no endpoint)"
                why = re.sub(r"\s+at /\S+\.rs:\d+\.?$", "", str(exc))  # zenoh's source path helps no user
                raise PeerLostError(
                    f"the monitor reached no router at {where} within {wait:g} s: is the team's router running "
                    f"there? ({why})"
                ) from None
            _log.info("monitor_waiting_for_router", error=str(exc))
            await asyncio.sleep(0.5)  # a bounded retry interval, not a synchronisation
    try:
        async for ev in tap.events():
            yield ev
    finally:
        await tap.close()


async def serve_monitor(
    team: Team | None,
    events: AsyncIterable[Event],
    host: str = "127.0.0.1",
    port: int = 8765,
    ready: Callable[[str], None] | None = None,
    *,
    mission: str | None = None,
    interval: float = 0.25,
    state: MonitorState | None = None,
    over: asyncio.Event | None = None,
) -> None:
    """Serve the live page for ``events`` on ``host:port`` until cancelled.

    ``team`` (or, without a spec, ``mission``) names the mission and gives the graph; ``ready``
    is called with the page's URL once it listens. When ``events`` ends (a replay finished), or
    ``over`` is set (the mission of a live page ended, though its router may still be up), the
    page stays up, marked ended. ``state`` lets the caller keep the view (a fresh one by
    default). :class:`MonitorError` if the port cannot be bound.
    """
    from ..graphview import graph_svg

    state = state if state is not None else MonitorState(team, mission)
    server = MonitorServer(state, graph_svg(team) if team is not None else None, host, port, interval)
    await server.start()

    def end() -> None:
        if not state.ended:
            state.ended = True
            state.version += 1
            server.changed()

    async def end_when_over(over: asyncio.Event) -> None:
        await over.wait()
        end()

    try:
        if ready is not None:
            ready(server.url)
        async with asyncio.TaskGroup() as tg:
            if over is not None:
                tg.create_task(end_when_over(over), name="monitor-over")
            async for ev in events:
                state.apply(ev)
                server.changed()
            end()
            await asyncio.Event().wait()  # keep serving the final view until cancelled
    except ExceptionGroup as group:  # the events' own error, as it was (end_when_over raises none)
        if len(group.exceptions) == 1:
            raise group.exceptions[0] from None
        raise
    finally:
        await server.close()
