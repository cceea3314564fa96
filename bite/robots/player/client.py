"""An asyncio client of one Player 3.x server connection (TCP, XDR).

The server speaks first: a 32-byte banner, then framed messages both ways (a 40-byte header, then
``size`` payload bytes). A request (REQ) is answered by an ACK or a NACK repeating its interface,
index and subtype; a command (CMD) gets no answer at all, and neither does a request to a device
the server does not have: Player drops it with a warning on its own console. So every request here
is bounded by a timeout, and :class:`PlayerError` names the device, the host and the port.

Data comes in one of two modes. PUSH (the server's default) sends every message as it is produced.
PULL (what Player's C client uses) holds data until the client sends REQ_DATA, then sends the ACK,
everything queued and a SYNCH message; :meth:`PlayerClient.pull` does one such round.

A frame whose payload does not decode is counted (``stats.bad``) and dropped by the handler that
reads it. A header that cannot be framed (a size over Player's own limit) ends the connection, as
would a closed socket: there is no way to find the next frame. :attr:`PlayerClient.closed` is set
then, and every pending request fails with :class:`ConnectionError`.
"""

from __future__ import annotations

import asyncio
import contextlib
import time
from collections.abc import Callable
from dataclasses import dataclass

import structlog

from ...errors import BiteError, WireError
from . import xdr
from .xdr import Header, Interf, Type

__all__ = ["ClientStats", "NoAnswer", "PlayerClient", "PlayerError"]

_log = structlog.get_logger("bite.player")

DataHandler = Callable[[Header, bytes], None]


class PlayerError(BiteError):
    """A Player server refused, or never answered, what bite asked of it."""


class NoAnswer(PlayerError):
    """A request got no answer in time: what Player does for a device it does not have."""


@dataclass
class ClientStats:
    """What went over one connection."""

    frames: int = 0  # frames received
    data: int = 0  # DATA frames received
    bad: int = 0  # frames dropped because they did not decode
    synchs: int = 0
    commands: int = 0  # CMD frames sent
    requests: int = 0


class PlayerClient:
    """One TCP connection to a Player server.

    Use as ``async with PlayerClient(host, port) as c:``. ``on_data`` receives every DATA frame
    (header and raw payload) on the event loop; it must not block. The reader task lives in the
    client's own task group, from :meth:`connect` to :meth:`close`.
    """

    def __init__(
        self,
        host: str,
        port: int,
        *,
        timeout: float = 2.0,
        on_data: DataHandler | None = None,
    ) -> None:
        self.host = host
        self.port = port
        self.timeout = timeout
        self.on_data = on_data
        self.version = ""
        self.stats = ClientStats()
        self.closed = asyncio.Event()
        self.error: BaseException | None = None
        self._reader: asyncio.StreamReader | None = None
        self._writer: asyncio.StreamWriter | None = None
        self._pending: dict[tuple[int, int, int], asyncio.Future[tuple[Header, bytes]]] = {}
        self._synch = asyncio.Event()
        self._tg: asyncio.TaskGroup | None = None
        self._task: asyncio.Task[None] | None = None

    @property
    def where(self) -> str:
        return f"{self.host}:{self.port}"

    async def __aenter__(self) -> PlayerClient:
        await self.connect()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    async def connect(self) -> None:
        """Open the connection and read the banner (bounded by ``timeout``).

        Raises ConnectionError (OSError) when nothing listens, PlayerError when what answers is
        not a Player server or says nothing within the timeout.
        """
        try:
            async with asyncio.timeout(self.timeout):
                self._reader, self._writer = await asyncio.open_connection(self.host, self.port)
                banner = await self._reader.readexactly(xdr.BANNER_SIZE)
        except TimeoutError:
            await self._drop_socket()
            raise PlayerError(f"Player server at {self.where}: no banner within {self.timeout:g} s") from None
        except asyncio.IncompleteReadError:
            await self._drop_socket()
            raise ConnectionError(f"Player server at {self.where} closed the connection before its banner") from None
        try:
            self.version = xdr.parse_banner(banner)
        except WireError as exc:
            await self._drop_socket()
            raise PlayerError(f"{self.where}: {exc}") from None
        self._tg = asyncio.TaskGroup()
        await self._tg.__aenter__()  # exited in close(): the reader lives in it
        self._task = self._tg.create_task(self._read(), name=f"player:{self.where}:reader")

    async def close(self) -> None:
        """Close the connection (the server unsubscribes everything, and Stage stops the robot)."""
        if self._task is not None:
            self._task.cancel()
        if self._tg is not None:
            tg, self._tg = self._tg, None
            with contextlib.suppress(BaseExceptionGroup, asyncio.CancelledError):
                await tg.__aexit__(None, None, None)
        self._task = None
        await self._drop_socket()
        self._fail_pending(ConnectionError(f"connection to {self.where} closed"))
        self.closed.set()

    async def _drop_socket(self) -> None:
        w, self._writer = self._writer, None
        if w is not None:
            w.close()
            with contextlib.suppress(OSError, TimeoutError):
                async with asyncio.timeout(0.5):
                    await w.wait_closed()

    def _fail_pending(self, exc: BaseException) -> None:
        for fut in self._pending.values():
            if not fut.done():
                fut.set_exception(exc)
        self._pending.clear()

    # -- sending ---------------------------------------------------------------------------------

    def _send(self, interf: int, index: int, typ: int, subtype: int, payload: bytes) -> None:
        if self._writer is None or self.closed.is_set():
            raise ConnectionError(f"not connected to {self.where}")
        head = Header(interf, index, typ, subtype, time.time(), len(payload))
        self._writer.write(xdr.encode_header(head) + payload)

    async def drain(self, seconds: float) -> None:
        """Wait up to ``seconds`` for what was written to go out (nothing raised)."""
        if self._writer is None:
            return
        with contextlib.suppress(OSError, TimeoutError):
            async with asyncio.timeout(seconds):
                await self._writer.drain()

    def command(self, interf: int, index: int, subtype: int, payload: bytes) -> None:
        """Send a command (no answer comes). ConnectionError when not connected."""
        self._send(interf, index, Type.CMD, subtype, payload)
        self.stats.commands += 1

    async def request(
        self, interf: int, index: int, subtype: int, payload: bytes = b"", *, wait: float | None = None
    ) -> bytes:
        """Send a request and return the ACK's payload.

        Raises PlayerError on a NACK, and on silence past ``timeout`` (Player's answer to a device
        it does not have), naming the device, host and port; ConnectionError if the link drops.
        """
        key = (interf, index, subtype)
        what = f"{Interf.name(interf)}:{index}"
        if key in self._pending:
            raise PlayerError(f"a request to {what} subtype {subtype} is already waiting at {self.where}")
        fut: asyncio.Future[tuple[Header, bytes]] = asyncio.get_running_loop().create_future()
        self._pending[key] = fut
        try:
            self._send(interf, index, Type.REQ, subtype, payload)
            self.stats.requests += 1
            async with asyncio.timeout(self.timeout if wait is None else wait):
                head, body = await fut
        except TimeoutError:
            raise NoAnswer(
                f"Player server at {self.where}: no answer from {what} (subtype {subtype}):"
                " the server has no such device, or it is stuck"
            ) from None
        finally:
            if self._pending.get(key) is fut:
                del self._pending[key]
        if head.type == Type.RESP_NACK:
            raise PlayerError(f"Player server at {self.where} refused request {subtype} to {what}")
        return body

    # -- the server's own requests ----------------------------------------------------------------

    async def devices(self) -> list[xdr.DevAddr]:
        """The devices on this connection's port."""
        body = await self.request(Interf.PLAYER, 0, xdr.PLAYER_REQ_DEVLIST)
        try:
            return xdr.decode_devlist(body)
        except WireError as exc:
            raise PlayerError(f"Player server at {self.where}: bad device list ({exc})") from None

    async def subscribe(self, interf: int, index: int, *, wait: float | None = None) -> str:
        """Open a device for reading and writing; returns the driver's name (e.g. "stage").

        PlayerError naming the device when the server lacks it (no answer, or a NACK) or grants
        an error mode.
        """
        what = f"{Interf.name(interf)}:{index}"
        wait = self.timeout if wait is None else wait
        try:
            body = await self.request(
                Interf.PLAYER, 0, xdr.PLAYER_REQ_DEV, xdr.encode_device_req(interf, index), wait=wait
            )
        except NoAnswer:
            raise PlayerError(
                f"Player server at {self.where} has no {what} (no answer to subscribing within {wait:g} s)"
            ) from None
        except PlayerError:
            raise PlayerError(f"Player server at {self.where} has no {what} (it refused the subscription)") from None
        try:
            _addr, access, name = xdr.decode_device_reply(body)
        except WireError as exc:
            raise PlayerError(f"Player server at {self.where}: bad reply subscribing {what} ({exc})") from None
        if access != xdr.OPEN_MODE:
            raise PlayerError(f"Player server at {self.where} could not open {what} (access {access})")
        return name

    async def datamode(self, mode: int) -> None:
        """Switch this connection to PUSH (1) or PULL (2)."""
        await self.request(Interf.PLAYER, 0, xdr.PLAYER_REQ_DATAMODE, xdr.encode_datamode(mode))

    async def replace_rule(self, interf: int = -1, index: int = -1, typ: int = Type.DATA, subtype: int = -1) -> None:
        """Keep only the newest queued message per (interface, index, type, subtype) matched."""
        payload = b"".join(xdr.encode_u32(v & 0xFFFFFFFF) for v in (interf, index, typ, subtype, 1))
        await self.request(Interf.PLAYER, 0, xdr.PLAYER_REQ_ADD_REPLACE_RULE, payload)

    async def pull(self, *, wait: float | None = None) -> None:
        """One PULL round: ask for data, return once the SYNCH that ends the round arrived
        (the DATA frames before it have gone to ``on_data`` by then).

        The server sends SYNCH only after at least one DATA message, so this waits for the
        simulation's next step when nothing is queued. PlayerError on silence past ``timeout``.
        """
        self._synch.clear()
        await self.request(Interf.PLAYER, 0, xdr.PLAYER_REQ_DATA, wait=wait)
        try:
            async with asyncio.timeout(self.timeout if wait is None else wait):
                await self._synch.wait()
        except TimeoutError:
            if self.closed.is_set():
                raise ConnectionError(f"connection to {self.where} closed") from None
            raise PlayerError(f"Player server at {self.where}: no data within {self.timeout:g} s") from None
        if self.closed.is_set():
            raise ConnectionError(f"connection to {self.where} closed")

    # -- receiving -------------------------------------------------------------------------------

    async def _read(self) -> None:
        assert self._reader is not None
        reader = self._reader
        try:
            while True:
                raw = await reader.readexactly(xdr.HEADER_SIZE)
                head = xdr.decode_header(raw)  # WireError: the stream cannot be framed any more
                body = await reader.readexactly(head.size) if head.size else b""
                self.stats.frames += 1
                self._dispatch(head, body)
        except (asyncio.IncompleteReadError, OSError, WireError) as exc:
            self.error = exc
            _log.info("player_link_lost", where=self.where, error=str(exc) or type(exc).__name__)
        finally:
            self._fail_pending(ConnectionError(f"connection to {self.where} lost"))
            self.closed.set()
            self._synch.set()  # a pull waiting for a round learns of the loss now

    def _dispatch(self, head: Header, body: bytes) -> None:
        if head.type == Type.DATA:
            self.stats.data += 1
            if self.on_data is not None:
                try:
                    self.on_data(head, body)
                except WireError as exc:
                    self.stats.bad += 1
                    _log.debug(
                        "player_frame_dropped",
                        where=self.where,
                        interf=head.interf,
                        subtype=head.subtype,
                        error=str(exc),
                    )
        elif head.type in (Type.RESP_ACK, Type.RESP_NACK):
            fut = self._pending.get((head.interf, head.index, head.subtype))
            if fut is not None and not fut.done():
                fut.set_result((head, body))
        elif head.type == Type.SYNCH:
            self.stats.synchs += 1
            self._synch.set()
        else:
            self.stats.bad += 1
