"""The simulated AIBO's camera servers: Tekkotsu's RawCam (10011) and SegCam (10012), as the robot runs them.

What it reproduces (docs/camera.md):

- started and stopped from the Controller's ``TekkotsuMon`` menu: ``!root "TekkotsuMon" "SegCam"``
  (5.x names ``RawCam``/``SegCam``; 4.x ``Raw Cam Server``/``Seg Cam Server``; exact, then
  case-insensitive prefix match) toggles; ``!select SegCam`` starts and ``!select #SegCam`` stops.
  A start announces ``load\\norg.tekkotsu.mon.VisionGUI\\nSegVisionGUI\\n10012\\n"rle" "10012" "udp" \\n``,
  a stop ``close\\nSegVisionGUI\\n`` and sends ``CloseConnection`` to the client;
- ``vision.rawcam.*`` / ``vision.segcam.*`` settings (``!set``) read at start: port, transport
  (UDP by default, or TCP), interval, compression, quality, skips;
- the camera captures at 30 Hz (ERS-7) or 25 Hz (2xx) of world time; the frame counter counts every
  capture; a server sends only to a connected client and only once ``interval`` ms have passed since
  the frame it last sent; timestamps are ms since boot;
- one client per server: UDP locks onto the first ``connection request`` sender, TCP stops
  listening while its client is connected and listens again when it goes;
- a frame that the link has not taken yet makes the next one dropped (counted), never queued.
"""

from __future__ import annotations

import asyncio
import contextlib
import fcntl
import struct
import termios
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import structlog

from ..kinematic import KinematicWorld
from .camframe import CLOSE, encode_rawcam_jpeg, encode_rawcam_planes, encode_segcam
from .camgeom import CAMERAS, COLORS
from .camrender import colorize, palette, render, targets_in_body

if TYPE_CHECKING:
    import numpy as np

__all__ = ["CameraCounters", "SimCamera"]

_log = structlog.get_logger("bite.aibo.camera")
UDP_MAX = 65507
_GUI = {"raw": ("RawVisionGUI", "raw", 10011), "seg": ("SegVisionGUI", "rle", 10012)}


@dataclass
class CameraCounters:
    """What the camera did, per stream (``raw``, ``seg``)."""

    captured: int = 0
    sent: dict[str, int] = field(default_factory=lambda: {"raw": 0, "seg": 0})
    dropped: dict[str, int] = field(default_factory=lambda: {"raw": 0, "seg": 0})
    refused: int = 0


class _Udp(asyncio.DatagramProtocol):
    def __init__(self, stream: _Stream) -> None:
        self.stream = stream

    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
        s = self.stream
        if s.client is None and data.startswith(b"connection request"):
            s.client = addr  # locked onto the first requester for as long as the server runs
        elif s.client != addr:
            s.cam.counters.refused += 1


class _Stream:
    """One camera server (RawCam or SegCam)."""

    def __init__(self, cam: SimCamera, kind: str) -> None:
        self.cam = cam
        self.kind = kind
        self.key = "rawcam" if kind == "raw" else "segcam"
        self.running = False
        self.transport = "udp"
        self.port = 0
        self.interval = 0.0
        self.last_sent = -1e9
        self.udp: asyncio.DatagramTransport | None = None
        self.client: tuple[str, int] | None = None
        self.server: asyncio.Server | None = None
        self.writer: asyncio.StreamWriter | None = None

    def setting(self, name: str, default: str) -> str:
        return self.cam.settings.get(f"vision.{self.key}.{name}", default).strip().lower()

    @property
    def connected(self) -> bool:
        return self.client is not None or (self.writer is not None and not self.writer.transport.is_closing())

    async def start(self) -> None:
        gui, arg, default = _GUI[self.kind]
        self.port = int(self.setting("port", str(default + self.cam.port_offset)))
        self.transport = "tcp" if self.setting("transport", "udp") == "tcp" else "udp"
        self.interval = float(self.setting("interval", "0")) / 1000.0
        host = self.cam.host
        self.running = True
        try:
            if self.transport == "udp":
                loop = asyncio.get_running_loop()
                self.udp, _ = await loop.create_datagram_endpoint(lambda: _Udp(self), local_addr=(host, self.port))
            else:
                await self._listen()
        except OSError:
            self.running = False
            raise
        self.last_sent = -1e9
        args = f'"{arg}" "{self.port}" "{self.transport}" '
        self.cam.announce(f"load\norg.tekkotsu.mon.VisionGUI\n{gui}\n{self.port}\n{args}\n")

    async def _listen(self) -> None:
        server = await asyncio.start_server(self._accept, self.cam.host, self.port, reuse_address=True)
        if self.running and self.server is None:
            self.server = server
        else:  # stopped (or listening again) while this one was binding
            server.close()

    async def _accept(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        if self.writer is not None or not self.running:
            self.cam.counters.refused += 1
            writer.transport.abort()
            return
        self.writer = writer
        if self.server is not None:
            self.server.close()  # one client: not listening while it is here
            self.server = None
        try:
            while await reader.read(4096):
                pass  # startSensors / stopSensors / refreshSensors: taken, not answered (no #POS yet)
        except (ConnectionError, OSError):
            pass
        finally:
            if self.writer is writer:
                self.writer = None
            writer.transport.abort()
            if self.running and self.server is None:
                with contextlib.suppress(OSError):
                    await self._listen()  # a daemon socket: listen again for the next client

    async def stop(self) -> None:
        if not self.running:
            return
        self.running = False
        self.send(CLOSE, force=True)
        if self.udp is not None:
            self.udp.close()
        self.udp, self.client = None, None
        if self.server is not None:
            self.server.close()
            self.server = None
        if self.writer is not None:
            t = self.writer.transport
            t.close() if t.get_write_buffer_size() == 0 else t.abort()  # a slow client may lose the goodbye
            self.writer = None
        self.cam.announce(f"close\n{_GUI[self.kind][0]}\n")

    def send(self, data: bytes, *, force: bool = False) -> bool:
        """Hand one frame to the link, or drop it when the previous one is still waiting."""
        if self.udp is not None and self.client is not None:
            waiting = self.udp.get_write_buffer_size()  # type: ignore[attr-defined]
            if len(data) > UDP_MAX or (not force and waiting > 0):
                return False
            self.udp.sendto(data, self.client)
            return True
        w = self.writer
        if w is not None and not w.transport.is_closing():
            if not force and w.transport.get_write_buffer_size() + _unsent(w) > len(data):
                return False  # more than one frame still waiting: drop this one
            w.write(data)
            return True
        return False


def _unsent(writer: asyncio.StreamWriter) -> int:
    """Bytes still in the kernel's send queue (Linux SIOCOUTQ; 0 where it cannot be asked)."""
    sock = writer.get_extra_info("socket")
    if sock is None or not hasattr(termios, "TIOCOUTQ"):
        return 0
    try:
        buf = fcntl.ioctl(sock.fileno(), termios.TIOCOUTQ, b"\0\0\0\0")
    except OSError:
        return 0
    return int(struct.unpack("<i", buf)[0])


class SimCamera:
    """The camera of one simulated AIBO in ``world`` (observer ``robot``), serving RawCam and SegCam."""

    def __init__(
        self,
        world: KinematicWorld,
        robot: str,
        host: str,
        *,
        model: str,
        flavor: str,
        markers: Mapping[str, str],
        head: Callable[[], tuple[float, float, float]],
        announce: Callable[[str], None],
        settings: Mapping[str, str],
        port_offset: int = 0,
    ) -> None:
        self.world = world
        self.robot = robot
        self.host = host
        self.spec = CAMERAS[model]
        self.colors = {r: c for r, c in markers.items() if c in COLORS}  # robot -> colour name
        self.markers = {r: COLORS[c][0] for r, c in self.colors.items()}  # robot -> colour index
        self.head = head
        self.announce = announce
        self.settings = settings
        self.port_offset = port_offset
        self.counters = CameraCounters()
        self.streams = {"raw": _Stream(self, "raw"), "seg": _Stream(self, "seg")}
        self.table = palette()
        self._boot = world.t
        self._period = 1.0 / self.spec.fps
        self._next = world.t
        world.on_step(self._step)

    async def start(self, kind: str) -> None:
        """Start the ``raw`` or ``seg`` server (a port in use is logged; the item stays off)."""
        try:
            await self.streams[kind].start()
        except OSError as exc:
            _log.warning("camera_port_taken", robot=self.robot, stream=kind, error=str(exc))

    async def stop(self, kind: str) -> None:
        """Stop the ``raw`` or ``seg`` server."""
        await self.streams[kind].stop()

    def default_port(self, kind: str) -> int:
        """The server's port unless ``!set vision.*.port`` says otherwise."""
        return _GUI[kind][2] + self.port_offset

    async def toggle(self, kind: str) -> None:
        """Start the server if stopped, stop it if running (what selecting its menu item does)."""
        stream = self.streams[kind]
        if stream.running:
            await stream.stop()
        else:
            try:
                await stream.start()
            except OSError as exc:
                _log.warning("camera_port_taken", robot=self.robot, stream=kind, error=str(exc))

    def running(self, kind: str) -> bool:
        """True when the ``raw`` or ``seg`` server runs."""
        return self.streams[kind].running

    async def close(self) -> None:
        """Stop both servers (power off)."""
        for stream in self.streams.values():
            await stream.stop()

    # -- every world step ------------------------------------------------------------------------

    def _step(self, t: float) -> None:
        if t < self._next:
            return
        missed = int((t - self._next) / self._period)
        self.counters.captured += missed + 1
        self._next += (missed + 1) * self._period
        ready = [s for s in self.streams.values() if s.running and s.connected and t - s.last_sent >= s.interval]
        if not ready:
            return
        ts, number = int((t - self._boot) * 1000), self.counters.captured
        me = self.world.bodies[self.robot]
        bodies = self.world.bodies.items()
        others = [(b.x, b.y, self.markers[r]) for r, b in bodies if r != self.robot and r in self.markers]
        targets = targets_in_body((me.x, me.y, me.heading), others)
        head = self.head()
        for s in ready:
            data = self._frame(s, head, targets, ts, number)
            if s.send(data):
                s.last_sent = t
                self.counters.sent[s.kind] += 1
            else:
                self.counters.dropped[s.kind] += 1

    def _frame(self, s: _Stream, head: tuple[float, float, float], targets: list, ts: int, number: int) -> bytes:  # type: ignore[type-arg]
        spec = self.spec
        if s.kind == "seg":
            skip = int(s.setting("skip", "1"))
            w, h = spec.layer_size(skip)
            image = render(spec, head, targets, w, h)
            rle = s.setting("compression", "rle") != "none"
            return encode_segcam(image, self.table, layer=5 - skip, ts=ts, frame=number, rle=rle)
        y_skip, uv_skip = int(s.setting("y_skip", "2")), int(s.setting("uv_skip", "3"))
        big = min(y_skip, uv_skip)
        w, h = spec.layer_size(big)
        yuv: np.ndarray = colorize(render(spec, head, targets, w, h), self.table)
        if s.setting("compression", "jpeg") == "jpeg" and abs(y_skip - uv_skip) <= 1:
            quality = int(s.setting("compress_quality", "85"))
            return encode_rawcam_jpeg(yuv, layer=5 - big, ts=ts, frame=number, quality=quality)
        step_y, step_uv = 1 << (y_skip - big), 1 << (uv_skip - big)
        return encode_rawcam_planes(
            yuv[::step_y, ::step_y, 0],
            yuv[::step_uv, ::step_uv, 1],
            yuv[::step_uv, ::step_uv, 2],
            y_layer=5 - y_skip,
            uv_layer=5 - uv_skip,
            ts=ts,
            frame=number,
        )
