"""One Tekkotsu server port as the simulated AIBO runs it: a daemon socket with one client at a time.

Tekkotsu's Wireless gives each server one socket that listens, takes one peer, and, being a
*daemon*, listens again once that peer goes (Wireless.cc); a second connect while the first is
there is refused. :class:`DaemonPort` does the same on a loopback address.
"""

from __future__ import annotations

import asyncio
import socket
from collections.abc import Awaitable, Callable

import structlog

__all__ = ["DaemonPort", "abort", "loopback_host", "port_free"]

_log = structlog.get_logger("bite.aibo.sim")
Handler = Callable[[asyncio.StreamReader, asyncio.StreamWriter], Awaitable[None]]


class DaemonPort:
    """One server port: listens, takes one client, stops listening until it goes."""

    def __init__(
        self,
        host: str,
        name: str,
        port: int,
        handler: Handler,
        *,
        refused: Callable[[str], None],
        gone: Callable[[DaemonPort], Awaitable[None]],
    ) -> None:
        self.host = host
        self.name = name
        self.port = port
        self.handler = handler
        self._refused = refused
        self._gone = gone
        self.server: asyncio.Server | None = None
        self.writer: asyncio.StreamWriter | None = None
        self.running = False
        self.clients = 0  # connections accepted so far
        self._handlers = 0
        self._tasks: set[asyncio.Task[object] | None] = set()
        self._idle = asyncio.Event()
        self._idle.set()

    async def listen(self) -> None:
        """Start the server (it listens until stopped)."""
        self.running = True
        await self._open()

    async def _open(self) -> None:
        if self.server is None and self.running:
            server = await asyncio.start_server(self._accept, self.host, self.port, reuse_address=True)
            if self.running and self.server is None:
                self.server = server
            else:  # stopped (or reopened) while we were binding
                server.close()

    async def stop(self) -> None:
        """Stop listening, cut the client, and wait (bounded) until its handler has ended."""
        self.running = False
        if self.server is not None:
            self.server.close()
            self.server = None
        self.drop()
        if asyncio.current_task() in self._tasks:
            return  # stopped from its own handler: nothing to wait for
        try:
            async with asyncio.timeout(2.0):
                await self._idle.wait()
        except TimeoutError:
            _log.warning("sim_port_handler_stuck", port=self.name)

    def drop(self) -> None:
        """Cut the current client, as a wireless drop would."""
        if self.writer is not None:
            abort(self.writer)
            self.writer = None

    async def _accept(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        if self.writer is not None or not self.running:
            self._refused(self.name)
            abort(writer)
            return
        self.writer = writer
        self.clients += 1
        self._handlers += 1
        me = asyncio.current_task()
        self._tasks.add(me)
        self._idle.clear()
        if self.server is not None:  # one client per port: stop listening while it is here
            self.server.close()
            self.server = None
        try:
            await self.handler(reader, writer)
        except (ConnectionError, asyncio.IncompleteReadError):
            pass
        finally:
            if self.writer is writer:
                self.writer = None
            abort(writer)
            try:
                await self._gone(self)
                await self._open()
            finally:
                self._tasks.discard(me)
                self._handlers -= 1
                if not self._handlers:
                    self._idle.set()


def abort(writer: asyncio.StreamWriter) -> None:
    """Close a connection at once (RST), as a robot dropping off the network would."""
    transport = writer.transport
    if not transport.is_closing():
        transport.abort()


def loopback_host(index: int, block: str = "127.0.1") -> str:
    """The address of the ``index``-th (1-based) simulated robot."""
    return f"{block}.{index}"


def port_free(host: str, port: int) -> bool:
    """True when ``host:port`` can be bound now."""
    with socket.socket() as s:
        try:
            s.bind((host, port))
        except OSError:
            return False
    return True
