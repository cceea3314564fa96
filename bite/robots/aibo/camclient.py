"""The adapter's camera client: read a RawCam or SegCam stream and keep the teammates it shows.

It speaks to the stream as Tekkotsu's own ``TCPVisionListener``/``UDPVisionListener`` do: over
UDP it sends ``connection request`` every 500 ms until a datagram comes back (again after 2 s of
silence), over TCP it reads concatenated frames and reconnects after a frame that does not parse.
Head angles come from WorldState (:meth:`CameraPerception.head_sample`, robot-boot milliseconds,
the same clock as the frames' timestamps), interpolated at each frame's time; a frame that arrives
before the head angles of its moment waits for them (only the newest such frame is kept). Without
any head sample at all the head is taken to be at zero. Sightings older than ``stale`` seconds of
robot time are not reported.
"""

from __future__ import annotations

import asyncio
import bisect
import contextlib
import socket
from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass

import structlog

from ..driver import Sighting
from .camframe import Frame, FrameError, FrameIncomplete, decode_frame
from .camgeom import CAMERAS, MARKER, Marker
from .vision import estimate, find_blobs, match_colors, segment_yuv

__all__ = ["CameraPerception", "CameraStats"]

_log = structlog.get_logger("bite.aibo.camera")
REQUEST = b"connection request"


@dataclass
class CameraStats:
    """What the camera client received."""

    frames: int = 0
    bytes: int = 0
    gaps: int = 0  # frames the robot captured but this client never got (dropped or skipped)
    garbled: int = 0
    closed: int = 0
    sightings: int = 0
    superseded: int = 0  # frames replaced by a newer one while waiting for their head angles
    skipped: int = 0  # frames received but left unprocessed because a newer one was there


class CameraPerception:
    """Teammates seen through one AIBO's camera (``markers``: teammate → default.col colour name)."""

    def __init__(
        self, robot: str, model: str, markers: Mapping[str, str], *, marker: Marker = MARKER, stale: float = 0.5
    ) -> None:
        self.robot = robot
        self.spec = CAMERAS[model]
        self.markers = {r: c for r, c in markers.items() if r != robot}
        self.marker = marker
        self.stale_ms = stale * 1000
        self.stats = CameraStats()
        self.seen: tuple[Sighting, ...] = ()
        self.seen_ts: int | None = None
        self.last: Frame | None = None
        self._heads: deque[tuple[int, float, float, float]] = deque(maxlen=256)
        self._last_number: int | None = None
        self._table: list[tuple[int, int, int]] = []
        self._indices: dict[str, int] = {}
        self._got = asyncio.Event()
        self._pending: Frame | None = None  # the newest frame still ahead of every head sample

    # -- what the adapter calls -----------------------------------------------------------------

    def head_sample(self, ts: int, tilt: float, pan: float, third: float) -> None:
        """Head angles reported at robot time ``ts`` (ms since boot)."""
        if self._heads and ts < self._heads[-1][0]:
            self._heads.clear()  # the robot rebooted
        self._heads.append((ts, tilt, pan, third))
        waiting = self._pending
        if waiting is not None and waiting.timestamp <= ts:
            self._pending = None
            self._perceive(waiting)

    def current(self, ts: int) -> tuple[Sighting, ...]:
        """The teammates of the latest frame, unless it is older than ``stale`` at robot time ``ts``."""
        if self.seen_ts is None or ts - self.seen_ts > self.stale_ms:
            return ()
        return self.seen

    def head_at(self, ts: int) -> tuple[float, float, float]:
        """Head angles at robot time ``ts``, interpolated between the WorldState samples around it."""
        h = self._heads
        if not h:
            return (0.0, 0.0, 0.0)
        times = [s[0] for s in h]
        i = bisect.bisect_left(times, ts)
        if i <= 0:
            return h[0][1:]
        if i >= len(h):
            return h[-1][1:]
        (t0, *a), (t1, *b) = h[i - 1], h[i]
        f = (ts - t0) / (t1 - t0) if t1 > t0 else 1.0
        return tuple(x + f * (y - x) for x, y in zip(a, b, strict=True))  # type: ignore[return-value]

    def on_frame(self, frame: Frame) -> None:
        """Take one decoded frame: find each teammate's blob and estimate where it is."""
        if frame.text is not None:
            if frame.text == "CloseConnection":
                self.stats.closed += 1
            return
        self.stats.frames += 1
        self.last = frame
        if self._last_number is not None and frame.number > self._last_number + 1:
            self.stats.gaps += frame.number - self._last_number - 1
        self._last_number = frame.number
        if frame.colors and frame.colors != self._table:
            self._table = list(frame.colors)
            self._indices = match_colors(self._table, set(self.markers.values()))
        image = frame.indices
        if image is None and frame.yuv is not None:
            image = segment_yuv(frame.yuv, self._table or _default_table())
            if not self._table:
                self._indices = match_colors(_default_table(), set(self.markers.values()))
        if image is None:
            return
        frame.indices = image
        if self._heads and frame.timestamp > self._heads[-1][0]:
            if self._pending is not None:
                self.stats.superseded += 1
            self._pending = frame  # perceived when the head angles of its moment have arrived
            return
        self._perceive(frame)

    def _perceive(self, frame: Frame) -> None:
        image = frame.indices
        assert image is not None
        wanted = {self._indices[c]: r for r, c in self.markers.items() if c in self._indices}
        blobs = find_blobs(image, wanted)
        head = self.head_at(frame.timestamp)
        seen = []
        for index, blob in blobs.items():
            est = estimate(blob, self.spec, head, frame.width, self.marker)
            if est is not None:
                seen.append(Sighting(wanted[index], est.distance, est.bearing))
        self.seen = tuple(sorted(seen, key=lambda s: s.robot))
        self.seen_ts = frame.timestamp
        self.stats.sightings += len(seen)
        self._got.set()

    async def next_frame(self) -> Frame:
        """Wait for the next image frame (for tests and tools)."""
        self._got.clear()
        await self._got.wait()
        assert self.last is not None
        return self.last

    # -- the stream ------------------------------------------------------------------------------

    async def run(self, host: str, port: int, transport: str = "udp") -> None:
        """Read the stream until cancelled (reconnecting as the stock client does)."""
        if transport == "tcp":
            await self._run_tcp(host, port)
        else:
            await self._run_udp(host, port)

    async def _run_udp(self, host: str, port: int) -> None:
        loop = asyncio.get_running_loop()
        queue: asyncio.Queue[bytes] = asyncio.Queue(maxsize=4)

        class _Proto(asyncio.DatagramProtocol):
            def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
                if queue.full():
                    queue.get_nowait()  # keep the newest: an old frame is worth less than a new one
                queue.put_nowait(data)

        transport, _ = await loop.create_datagram_endpoint(_Proto, remote_addr=(host, port))
        try:
            flowing = False
            while True:
                if not flowing:
                    transport.sendto(REQUEST)
                try:
                    data = await asyncio.wait_for(queue.get(), 0.5 if not flowing else 2.0)
                except TimeoutError:
                    flowing = False
                    continue
                flowing = True
                while not queue.empty():  # behind: only the newest frame is worth the work
                    data = queue.get_nowait()
                    self.stats.skipped += 1
                self.stats.bytes += len(data)
                try:
                    frame, _ = decode_frame(data)
                except FrameError as exc:
                    self.stats.garbled += 1
                    _log.warning("camera_frame_garbled", robot=self.robot, error=str(exc))
                    continue
                self.on_frame(frame)
        finally:
            transport.close()

    async def _run_tcp(self, host: str, port: int) -> None:
        backoff = 0.1
        while True:
            try:
                sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 16384)  # never a backlog of old frames
                sock.setblocking(False)
                connected = False
                try:
                    await asyncio.wait_for(asyncio.get_running_loop().sock_connect(sock, (host, port)), 5.0)
                    connected = True
                finally:
                    if not connected:  # failed or cancelled: the socket is ours to close
                        sock.close()
                reader, writer = await asyncio.open_connection(sock=sock)
            except (OSError, TimeoutError):
                await asyncio.sleep(backoff)
                backoff = min(2.0, backoff * 2)
                continue
            backoff = 0.1
            try:
                await self._read_tcp(reader)
            except (ConnectionError, OSError):
                pass
            finally:
                writer.transport.abort()
                with contextlib.suppress(OSError, ConnectionError):
                    await writer.wait_closed()
            await asyncio.sleep(0.5)  # as TCPListener: try again every 500 ms

    async def _read_tcp(self, reader: asyncio.StreamReader) -> None:
        buf = bytearray()
        while data := await reader.read(65536):
            buf += data
            self.stats.bytes += len(data)
            newest: Frame | None = None
            while buf:
                try:
                    frame, used = decode_frame(bytes(buf))
                except FrameIncomplete:
                    break
                except FrameError as exc:
                    self.stats.garbled += 1
                    _log.warning("camera_frame_garbled", robot=self.robot, error=str(exc))
                    return  # the stream is out of step: reconnect
                del buf[:used]
                if frame.text is not None:
                    self.on_frame(frame)
                else:
                    self.stats.skipped += newest is not None
                    newest = frame  # behind: only the newest frame is worth the work
            if newest is not None:
                self.on_frame(newest)


def _default_table() -> list[tuple[int, int, int]]:
    from .camrender import palette

    return palette()
