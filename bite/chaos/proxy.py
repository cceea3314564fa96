"""A userspace TCP proxy between one agent and the router: delay, bandwidth, stalls, partitions.

This machine has no ``tc netem``, so links are shaped where etcd's robustness tests shape theirs:
in a proxy. An agent connects to the proxy's loopback port instead of the router's; every byte
the proxy relays (both directions, every connection) goes through a bounded queue and is released
no earlier than its arrival plus the profile's delay and jitter, after the bytes before it (order
is kept, as TCP keeps it), and no faster than the bandwidth allows.

Faults the nemesis drives at run time:

- :meth:`LinkProxy.blackhole`: nothing is forwarded and no new connection reaches the router
  until healed; bytes wait in the (bounded) queues and TCP backpressure holds the rest, which
  is what a partition does to a TCP link: keepalives stop, both ends' leases run out;
- stalls (the profile's, or :meth:`LinkProxy.shape` with another profile): random short
  blackholes, the stand-in for wireless loss over TCP;
- :meth:`LinkProxy.reset`: every open connection is aborted (both sides see a reset).

Run :meth:`LinkProxy.serve` as a task; cancelling it closes every connection.
"""

from __future__ import annotations

import asyncio
import contextlib
import random
import socket

import structlog

from .linkprofile import PROFILES, LinkProfile

__all__ = ["LinkProxy"]

_log = structlog.get_logger("bite.chaos.proxy")
CHUNK = 64 * 1024
QUEUE = 64  # chunks in flight per direction, per connection
MAX_STALLS = 100_000  # the stall loop's bound (at most this many stalls per proxy)


class LinkProxy:
    """Relays TCP between agents on a free loopback port and ``upstream`` (host, port)."""

    def __init__(self, name: str, upstream: tuple[str, int], profile: LinkProfile | None = None, seed: int = 0):
        self.name = name
        self.upstream = upstream
        self.profile = profile or PROFILES["loopback"]
        self.base = self.profile  # what the link returns to when a shaping fault heals
        self.rng = random.Random(seed)
        self._sock = socket.socket()
        self._sock.bind(("127.0.0.1", 0))
        self._sock.listen(16)
        self.port = int(self._sock.getsockname()[1])
        self._holes = 0  # blackhole requests in force
        self._stalled = False
        self._open = asyncio.Event()
        self._open.set()
        self._shape_changed = asyncio.Event()
        self._writers: set[asyncio.StreamWriter] = set()
        self.connections = 0
        self.resets = 0
        self.relayed = 0  # bytes
        self.stalls = 0

    @property
    def endpoint(self) -> str:
        """The zenoh endpoint an agent connects to."""
        return f"tcp/127.0.0.1:{self.port}"

    # -- control --------------------------------------------------------------------------------

    def blackhole(self, on: bool) -> None:
        """Start (``True``) or end a partition of this link; nested requests count."""
        self._holes = max(0, self._holes + (1 if on else -1))
        self._gate()
        _log.info("link_blackhole", link=self.name, on=on, holes=self._holes)

    def shape(self, profile: LinkProfile) -> None:
        """Shape the link with ``profile`` from now on (delay, bandwidth, stalls)."""
        self.profile = profile
        self._shape_changed.set()
        _log.info("link_shaped", link=self.name, profile=profile.name)

    def reset(self) -> None:
        """Abort every open connection through this link (counted in :attr:`resets`)."""
        self._abort_all()
        self.resets += 1
        _log.info("link_reset", link=self.name, resets=self.resets)

    def _abort_all(self) -> None:
        for w in list(self._writers):
            w.transport.abort()

    def _gate(self) -> None:
        if self._holes or self._stalled:
            self._open.clear()
        else:
            self._open.set()

    # -- relaying -------------------------------------------------------------------------------

    async def serve(self) -> None:
        """Relay until cancelled; every connection's tasks live in this task group."""
        async with asyncio.TaskGroup() as tg:

            def accepted(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
                tg.create_task(self._connection(reader, writer), name=f"proxy:{self.name}")

            server = await asyncio.start_server(accepted, sock=self._sock, limit=CHUNK)
            tg.create_task(self._stall_loop(), name=f"stalls:{self.name}")
            try:
                await asyncio.Future()  # until cancelled
            finally:
                server.close()
                self._abort_all()

    async def _connection(self, c_reader: asyncio.StreamReader, c_writer: asyncio.StreamWriter) -> None:
        self._writers.add(c_writer)
        try:
            await self._open.wait()  # a partitioned link lets no new connection through
            try:
                u_reader, u_writer = await asyncio.open_connection(*self.upstream, limit=CHUNK)
            except OSError:
                return  # the router is down: the agent sees the connection close, and retries
            self._writers.add(u_writer)
            self.connections += 1
            try:
                async with asyncio.TaskGroup() as tg:
                    tg.create_task(self._pipe(c_reader, u_writer))
                    tg.create_task(self._pipe(u_reader, c_writer))
            except* (OSError, asyncio.IncompleteReadError):
                pass
            finally:
                self._writers.discard(u_writer)
                u_writer.transport.abort()
        finally:
            self._writers.discard(c_writer)
            c_writer.transport.abort()

    async def _pipe(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        """Relay one direction; when it ends (EOF, error), abort both ends."""
        queue: asyncio.Queue[tuple[float, bytes]] = asyncio.Queue(QUEUE)
        loop = asyncio.get_running_loop()
        state = {"release": 0.0, "wire": 0.0}

        async def read() -> None:
            while True:
                data = await reader.read(CHUNK)
                if not data:
                    await queue.put((0.0, b""))
                    return
                p, now = self.profile, loop.time()
                if p.bandwidth_bps:
                    state["wire"] = max(state["wire"], now) + len(data) * 8 / p.bandwidth_bps
                    now = state["wire"]
                delay = (p.delay_ms + self.rng.uniform(0.0, p.jitter_ms)) / 1e3
                state["release"] = max(state["release"], now + delay)
                await queue.put((state["release"], data))

        async def write() -> None:
            while True:
                at, data = await queue.get()
                if not data:
                    break
                wait = at - loop.time()
                if wait > 0:
                    await asyncio.sleep(wait)
                await self._open.wait()
                writer.write(data)
                await writer.drain()
                self.relayed += len(data)
            writer.transport.abort()

        try:
            async with asyncio.TaskGroup() as tg:
                tg.create_task(read())
                tg.create_task(write())
        finally:
            writer.transport.abort()

    async def _stall_loop(self) -> None:
        """Random stalls per the current profile, until cancelled (at most MAX_STALLS)."""
        for _ in range(MAX_STALLS):
            p = self.profile
            if not p.stall_rate:
                self._shape_changed.clear()
                await self._shape_changed.wait()
                continue
            self._shape_changed.clear()
            with contextlib.suppress(TimeoutError):
                async with asyncio.timeout(self.rng.expovariate(p.stall_rate)):
                    await self._shape_changed.wait()
                continue  # the profile changed: draw again with the new one
            self._stalled = True
            self.stalls += 1
            self._gate()
            try:
                await asyncio.sleep(p.stall_ms / 1e3)
            finally:
                self._stalled = False
                self._gate()
