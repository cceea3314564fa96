"""The AIBO driver: Tekkotsu's remote-control servers behind bite's robot driver interface.

What it does, as the robot's quirks require (docs/tekkotsu.md):

- reads the Controller's (10020) TekkotsuMon menu to learn the Tekkotsu flavor (5.x or 4.x item
  names) and which servers already run, switches the others on with ``!select``, and connects as
  soon as their ``load`` announcement comes (it knows the real window names, ``WalkGUI``…, and the
  menu names older simulators announced); nothing on this path waits out a timeout;
- sends ``f``, ``s`` and ``r`` together as whole 5-byte records, resent at a steady rate (10 Hz of
  robot time, far under the 3 s dead-man); skips a resend rather than queue behind a stalled link,
  so a record is never split across a connection that breaks;
- clamps every value to -1…1 (ERS-7 tilt to -1…0); ``\\n``-only lines on the e-stop;
- sends ``start`` once connected (the robot boots in e-stop) and ``stop`` on shutdown and on any
  error; zeroes the walk first;
- reconnects with backoff when a link drops; the 5.x walk server stops itself at its next 500 ms
  check once its client is gone, so the walk is reconnected at once when it still runs and
  re-selected when its ``close`` (or the menu) says it stopped; while the robot stays out of reach longer than
  ``unavailable_after``, :meth:`next_reading` raises :class:`~bite.errors.RobotUnavailable`;
- a robot of another model than configured fails :meth:`start` at once, with one error naming both;
- decodes WorldState (format A by its in-band counts, model name checked; format B for 2.4),
  resynchronising on the next packet after a garbled one, and turns it into readings: head angles,
  IR distances, accelerations, buttons. The pose is dead-reckoned from the commanded velocities,
  scaled by the model's speed table (an AIBO reports no odometry); teammates are seen through the
  camera (``perception="camera"``: the SegCam stream, :mod:`.camclient`, :mod:`.vision`), or, for
  tests and for measuring that, taken from the simulator's ground-truth feed
  (``perception="truth"``, port 10090).

Its timers follow the robot's clock (``speed`` times real time), so a simulated world running
faster stays faithful.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import math
import shlex
import socket
from collections.abc import Awaitable, Callable, Mapping
from dataclasses import dataclass, field

import structlog

from ...errors import BiteError, RobotUnavailable
from ..driver import DriverBase, Reading, Sighting
from .camclient import CameraPerception
from .controller import ControllerClient
from .protocol import (
    FLAVORS,
    MODELS,
    PORTS,
    IncompleteError,
    Ports,
    WorldState,
    WorldStateError,
    decode_worldstate,
    record,
)

__all__ = ["AiboDriver", "AiboStats", "ScaledClock"]

_log = structlog.get_logger("bite.aibo")
SERVERS = ("walk", "head", "worldstate")


class ScaledClock:
    """Robot time running ``speed`` times faster than real time."""

    def __init__(self, speed: float = 1.0) -> None:
        self.speed = speed

    def now(self) -> float:
        loop = asyncio.get_running_loop()
        return loop.time() * self.speed

    async def sleep(self, seconds: float) -> None:
        await asyncio.sleep(max(0.0, seconds) / self.speed)


@dataclass
class AiboStats:
    """The adapter's message counts (rates are these over the run's time)."""

    walk_records: int = 0
    head_records: int = 0
    worldstate_packets: int = 0
    worldstate_bytes: int = 0
    garbled: int = 0
    reconnects: int = 0
    skipped_resends: int = 0
    perception_lines: int = 0
    selects: int = 0  # !select lines sent for servers
    started_in: float = 0.0  # seconds (real time) start() took to reach a released e-stop
    last_reconnect: float = 0.0  # seconds (real time) the last reconnection took
    camera_restarts: int = 0
    estop: list[str] = field(default_factory=list)


class _Link:
    """One TCP connection to one server port."""

    def __init__(self, name: str) -> None:
        self.name = name
        self.reader: asyncio.StreamReader | None = None
        self.writer: asyncio.StreamWriter | None = None

    @property
    def up(self) -> bool:
        return self.writer is not None and not self.writer.transport.is_closing()

    def close(self) -> None:
        if self.writer is not None:
            self.writer.transport.abort()
        self.reader = self.writer = None


class AiboDriver(DriverBase):
    """Drives one AIBO running Tekkotsu (or the simulator) at ``host``."""

    capabilities = frozenset({"head", "camera", "odometry"})

    def __init__(
        self,
        robot: str,
        host: str,
        *,
        model: str = "ERS-7",
        flavor: str | None = None,
        ports: Ports = PORTS,
        speed: float = 1.0,
        resend_hz: float = 10.0,
        perception: str | bool = "camera",
        markers: Mapping[str, str] | None = None,
        camera: str = "seg",
        pose: tuple[float, float, float] = (0.0, 0.0, 0.0),
        connect_timeout: float = 5.0,
        unavailable_after: float = 5.0,
    ) -> None:
        if model not in MODELS:
            raise BiteError(f"unknown AIBO model {model!r} (models: {', '.join(MODELS)})")
        if flavor is not None and flavor not in FLAVORS:
            raise BiteError(f"unknown Tekkotsu flavor {flavor!r} (flavors: {', '.join(FLAVORS)})")
        self.robot = robot
        self.host = host
        self.model = MODELS[model]
        self.ports = ports
        self.clock = ScaledClock(speed)
        self.resend_period = 1.0 / resend_hz
        # "camera" (the default: what a real robot sees), "truth" (the simulator's feed), "none";
        # True and False are the old spellings of "truth" and "none"
        mode = ("truth" if perception else "none") if isinstance(perception, bool) else perception
        if mode not in ("camera", "truth", "none"):
            raise BiteError(f"unknown perception {perception!r} (camera, truth or none)")
        self.perception = mode
        self.use_perception = mode == "truth"
        self.camera = camera  # "seg" (SegCam, segmented on board) or "raw" (RawCam JPEG)
        self.vision = CameraPerception(robot, model, markers or {}) if mode == "camera" else None
        self._camera_on = False
        self._camera_task: asyncio.Task[None] | None = None
        self.connect_timeout = connect_timeout
        self.unavailable_after = unavailable_after
        self.stats = AiboStats()
        self._links = {n: _Link(n) for n in ("controller", "estop", "walk", "head", "worldstate", "perception")}
        self._components = [0.0, 0.0, 0.0]
        self._head = (0.0, 0.0)  # pan, tilt normalised
        self._head_dirty = True
        self._x, self._y, self._heading = pose
        self._last_ts: int | None = None
        self._seen: tuple[Sighting, ...] = ()
        self._latest = Reading(0.0, self._x, self._y, self._heading)
        self._fresh = asyncio.Event()
        self._ctl = ControllerClient(robot, flavor, SERVERS)  # what the Controller told us
        self._estopped = True
        self._estop_changed = asyncio.Event()
        self._down_since: float | None = None
        self._closing = False
        self._fatal: BiteError | None = None
        self._tg: asyncio.TaskGroup | None = None
        self._tasks: list[asyncio.Task[None]] = []
        self._started_at = 0.0

    @property
    def flavor(self) -> str | None:
        """The Tekkotsu version: as configured, else as the robot's menu (and WorldState) showed it."""
        return self._ctl.flavor

    # -- lifecycle ------------------------------------------------------------------------------

    async def start(self) -> None:
        """Connect every server and release the e-stop (bounded by ``connect_timeout`` each)."""
        loop = asyncio.get_running_loop()
        self._started_at = loop.time()
        self._tg = asyncio.TaskGroup()
        await self._tg.__aenter__()  # exited in close(): the links' readers live in it
        try:
            await self._connect_all()
        except (OSError, TimeoutError) as exc:
            await self._teardown()
            raise RobotUnavailable(f"AIBO {self.robot} at {self.host}: cannot connect ({exc})") from None
        await self._first_reading()  # the right model, before anything else is switched on
        if self.vision is not None:
            try:
                await self._start_camera()
            except (OSError, TimeoutError) as exc:
                await self._teardown()
                raise RobotUnavailable(f"AIBO {self.robot} at {self.host}: the camera did not start ({exc})") from None
        for job in (self._resend, self._supervise):
            self._tasks.append(self._tg.create_task(job(), name=f"aibo:{self.robot}:{job.__name__}"))
        if self.vision is not None:
            self._tasks.append(self._tg.create_task(self._watch_camera(), name=f"aibo:{self.robot}:watch_camera"))
        await self._send_estop("start")
        try:
            async with asyncio.timeout(self.connect_timeout):
                while self._estopped:
                    self._estop_changed.clear()
                    await self._estop_changed.wait()
        except TimeoutError:
            await self.close()
            raise RobotUnavailable(f"AIBO {self.robot} at {self.host}: the e-stop did not release") from None
        self.stats.started_in = loop.time() - self._started_at

    async def _first_reading(self) -> None:
        """Wait for the first WorldState packet (32 ms on a live robot); a wrong model fails here, once."""
        try:
            async with asyncio.timeout(self.connect_timeout):
                while self._fatal is None and self.stats.worldstate_packets == 0:
                    self._fresh.clear()
                    await self._fresh.wait()
        except TimeoutError:
            await self._teardown()
            raise RobotUnavailable(f"AIBO {self.robot} at {self.host}: no WorldState packet") from None
        if self._fatal is not None:
            await self._teardown()
            raise self._fatal

    async def close(self) -> None:
        """Zero the walk, engage the e-stop, close every link (bounded)."""
        self._closing = True
        self._components = [0.0, 0.0, 0.0]
        with contextlib.suppress(OSError, ConnectionError):
            self._write_walk(force=True)
            if self._camera_on:  # leave the camera server as it was found
                self._write("controller", f'!root "TekkotsuMon" "{self._camera_item()}"\n'.encode())
            await self._send_estop("stop")
            for link in self._links.values():
                if link.writer is not None:
                    with contextlib.suppress(TimeoutError):
                        await asyncio.wait_for(link.writer.drain(), 0.5)
        await self._teardown()

    async def _teardown(self) -> None:
        """Cancel the adapter's tasks, wait for them, close every link. A cancellation of the
        caller while it waits is not swallowed: it propagates, once the links are closed."""
        for t in self._tasks:
            t.cancel()
        try:
            if self._tg is not None:
                tg, self._tg = self._tg, None
                try:
                    await tg.__aexit__(None, None, None)
                except BaseExceptionGroup as group:  # a job failed: the robot is going away anyway
                    _log.warning("aibo_task_failed", robot=self.robot, errors=[repr(e) for e in group.exceptions])
        finally:
            self._tasks.clear()
            for link in self._links.values():
                link.close()

    # -- the driver interface -------------------------------------------------------------------

    def walk(self, forward: float, strafe: float, turn: float) -> None:
        self._components = [_unit(v) for v in self.model.speeds.normalise(forward, strafe, turn)]

    def head(self, pan: float, tilt: float = 0.0) -> None:
        m = self.model
        pan_v = _unit(pan / m.pan[1] if pan >= 0 else -pan / m.pan[0])
        tilt_v = _unit(tilt / m.tilt[1] if tilt > 0 and m.tilt[1] > 0 else (-tilt / m.tilt[0] if tilt < 0 else 0.0))
        if m.name == "ERS-7":
            tilt_v = min(0.0, tilt_v)
        new = (pan_v, tilt_v)
        if new != self._head:
            self._head = new
            self._head_dirty = True

    def figures(self, wall_s: float) -> dict[str, float]:
        """The adapter's traffic over ``wall_s`` seconds: records and packets per second, reconnects."""
        st = self.stats
        return {
            "adapter.walk_records_per_s": round(st.walk_records / wall_s, 1),
            "adapter.head_records_per_s": round(st.head_records / wall_s, 1),
            "adapter.worldstate_per_s": round(st.worldstate_packets / wall_s, 1),
            "adapter.reconnects": float(st.reconnects),
            "adapter.garbled": float(st.garbled),
        }

    def stop(self) -> None:
        self._components = [0.0, 0.0, 0.0]
        with contextlib.suppress(OSError, ConnectionError):
            self._write_walk(force=True)

    @property
    def latest(self) -> Reading:
        return self._latest

    async def next_reading(self) -> Reading:
        while True:
            self._check_available()
            self._fresh.clear()
            try:
                async with asyncio.timeout(1.0):
                    await self._fresh.wait()
                return self._latest
            except TimeoutError:
                continue  # re-check availability; a live robot pushes every 32 ms

    @property
    def estopped(self) -> bool:
        """The robot's e-stop as it last reported it."""
        return self._estopped

    def _check_available(self) -> None:
        if self._fatal is not None:
            raise self._fatal
        if self._down_since is None:
            return
        down = asyncio.get_running_loop().time() - self._down_since
        if down > self.unavailable_after:
            raise RobotUnavailable(f"AIBO {self.robot} at {self.host} unreachable for {down:.1f} s")

    # -- connecting -----------------------------------------------------------------------------

    async def _connect_all(self) -> None:
        await self._open("controller", self.ports.controller, self._ctl.read)
        await self._open("estop", self.ports.estop, self._read_estop)
        self._links["estop"].writer.write(b"refresh\n")  # type: ignore[union-attr]
        await self._discover()
        for name in SERVERS:
            if not self._ctl.running[name]:
                self._request(name)  # all at once: their start-ups overlap
        for name in SERVERS:
            await self._reach(name)
        if self.use_perception:
            try:
                await self._open("perception", self.ports.perception, self._read_perception, attempts=1)
            except OSError:
                _log.info("no_perception_feed", robot=self.robot, host=self.host)
                self.use_perception = False

    async def _discover(self) -> None:
        """Enter TekkotsuMon: its refresh names the flavor and shows which servers run (``#``)."""
        if self.flavor == "2.4":
            return  # Tekkotsu 2.4's menu is not known from its sources: select blindly
        self._ctl.menu_seen.clear()
        self._write("controller", b'!select "TekkotsuMon"\n')
        try:
            async with asyncio.timeout(self.connect_timeout / 2):
                await self._ctl.menu_seen.wait()
        except TimeoutError:  # not a Tekkotsu menu we know: fall back to selecting every flavor's names
            _log.warning("aibo_menu_unknown", robot=self.robot, host=self.host)

    def _camera_item(self) -> str:
        names = {"seg": ("SegCam", "Seg Cam Server"), "raw": ("RawCam", "Raw Cam Server")}[self.camera]
        return names[0] if (self.flavor or "5.x") == "5.x" else names[1]

    async def _start_camera(self) -> None:
        """Start the camera server from the TekkotsuMon menu (a toggle) and read its stream."""
        gui = "SegVisionGUI" if self.camera == "seg" else "RawVisionGUI"
        for _ in range(2):  # a server left running by someone else is stopped by the first toggle
            announced = self._ctl.window_changed(gui)
            self._write("controller", f'!root "TekkotsuMon" "{self._camera_item()}"\n'.encode())
            try:
                async with asyncio.timeout(self.connect_timeout):
                    await announced.wait()
            except TimeoutError:
                raise TimeoutError(f"the camera server {self._camera_item()!r} did not announce itself") from None
            if self._ctl.windows.get(gui) is not None:
                break
        else:
            raise TimeoutError(f"the camera server {self._camera_item()!r} did not start")
        self._camera_on = True
        default = 10011 if self.camera == "raw" else 10012
        port, raw_args = self._ctl.windows.get(gui) or (default, "")
        args = shlex.split(raw_args)
        transport = args[2] if len(args) > 2 else "udp"
        assert self._tg is not None and self.vision is not None
        job = self.vision.run(self.host, port, transport)
        self._camera_task = self._tg.create_task(job, name=f"aibo:{self.robot}:camera")
        self._tasks.append(self._camera_task)

    async def _watch_camera(self) -> None:
        """Restart the camera stream after 2 s of robot time without a frame (stopped, moved, or lost us)."""
        assert self.vision is not None
        frames, quiet_since = -1, self.clock.now()
        while True:
            await self.clock.sleep(0.5)
            if self.vision.stats.frames != frames:
                frames, quiet_since = self.vision.stats.frames, self.clock.now()
                continue
            if self.clock.now() - quiet_since < 2.0 or not self._links["controller"].up or self._closing:
                continue
            if self._camera_task is not None:
                self._camera_task.cancel()
            self._camera_on = False
            _log.warning("aibo_camera_silent", robot=self.robot, restarts=self.stats.camera_restarts)
            with contextlib.suppress(OSError, TimeoutError):
                await self._start_camera()
            self.stats.camera_restarts += 1
            quiet_since = self.clock.now()

    def _request(self, name: str) -> None:
        """``!select`` a server by its menu name (every flavor's name while the flavor is unknown)."""
        for line in self._ctl.selects(name):
            self._write("controller", line)
            self.stats.selects += 1

    async def _reach(self, name: str) -> None:
        """Connect to a server as soon as it listens, switching it on again if it stopped (bounded)."""
        loop = asyncio.get_running_loop()
        deadline = loop.time() + self.connect_timeout
        reader = {"walk": self._hold, "head": self._hold, "worldstate": self._read_worldstate}[name]
        ctl = self._ctl
        changed = ctl.changed[name]
        while True:
            if not ctl.running[name] and not ctl.pending[name]:
                self._request(name)
            changed.clear()
            try:
                await self._open(name, ctl.ports.get(name, getattr(self.ports, name)), reader, attempts=1)
                break
            except OSError:
                if loop.time() > deadline:
                    raise
            with contextlib.suppress(TimeoutError):  # woken at once by its load (or close)
                await asyncio.wait_for(changed.wait(), 0.05)
        if name == "walk":
            self._write_walk(force=True)

    async def _open(
        self, name: str, port: int, reader: Callable[[asyncio.StreamReader], Awaitable[None]], attempts: int = 0
    ) -> None:
        """Connect ``name`` (retrying refused connects until ``connect_timeout``) and start its reader."""
        loop = asyncio.get_running_loop()
        deadline = loop.time() + self.connect_timeout
        tries = 0
        while True:
            tries += 1
            try:
                r, w = await asyncio.wait_for(asyncio.open_connection(self.host, port), self.connect_timeout)
                break
            except OSError:
                if (attempts and tries >= attempts) or loop.time() > deadline:
                    raise
                await asyncio.sleep(0.05)
        sock = w.get_extra_info("socket")
        if sock is not None:
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        link = self._links[name]
        link.reader, link.writer = r, w
        assert self._tg is not None
        self._tasks.append(self._tg.create_task(self._guard(name, reader, r), name=f"aibo:{self.robot}:{name}"))

    async def _guard(
        self, name: str, reader: Callable[[asyncio.StreamReader], Awaitable[None]], stream: asyncio.StreamReader
    ) -> None:
        """Run a link's reader; a broken link is for the supervisor, a fatal error for the agent."""
        try:
            await reader(stream)  # made here, so a task cancelled before it starts leaves no coroutine behind
        except (ConnectionError, asyncio.IncompleteReadError, OSError):
            pass
        except BiteError as exc:
            self._fatal = exc
            self._fresh.set()
        except Exception as exc:  # a reader must never take the agent down: report it instead
            _log.exception("aibo_reader_failed", robot=self.robot, link=name)
            self._fatal = RobotUnavailable(f"AIBO {self.robot}: {name} reader failed: {exc!r}")
            self._fresh.set()
        link = self._links[name]
        if link.reader is not None and not self._closing:
            link.close()
            if self._fatal is None:  # a fatal error is reported once, by whoever drives the robot
                _log.warning("aibo_link_lost", robot=self.robot, link=name)

    async def _supervise(self) -> None:
        """Reconnect lost links with backoff; a server that stopped meanwhile is selected again."""
        loop = asyncio.get_running_loop()
        backoff = 0.1
        while True:
            await self.clock.sleep(self.resend_period)
            links = ("controller", "estop", *SERVERS, *(("perception",) if self.use_perception else ()))
            needed = [n for n in links if not self._links[n].up]
            if not needed:
                self._down_since = None
                backoff = 0.1
                continue
            if self._down_since is None:
                self._down_since = loop.time()
            if self._fatal is not None:
                return  # a robot that cannot be driven is not reconnected
            t0 = loop.time()
            try:
                if "controller" in needed:
                    await self._open("controller", self.ports.controller, self._ctl.read, attempts=1)
                    self._write("controller", b'!select "TekkotsuMon"\n')  # what ran while we were away
                if "estop" in needed:
                    await self._open("estop", self.ports.estop, self._read_estop, attempts=1)
                    await self._send_estop("start")
                for name in SERVERS:
                    if name in needed:
                        await self._reach(name)
                if "perception" in needed:
                    await self._open("perception", self.ports.perception, self._read_perception, attempts=1)
                self.stats.reconnects += 1
                self.stats.last_reconnect = loop.time() - t0
                took = round(self.stats.last_reconnect, 3)
                _log.info("aibo_reconnected", robot=self.robot, links=needed, seconds=took)
            except (OSError, TimeoutError):
                await asyncio.sleep(backoff)
                backoff = min(2.0, backoff * 2)

    # -- sending --------------------------------------------------------------------------------

    def _write(self, name: str, data: bytes) -> bool:
        link = self._links[name]
        if not link.up:
            return False
        assert link.writer is not None
        link.writer.write(data)
        return True

    def _write_walk(self, *, force: bool = False) -> None:
        link = self._links["walk"]
        if not link.up:
            return
        assert link.writer is not None
        if not force and link.writer.transport.get_write_buffer_size() > 0:
            self.stats.skipped_resends += 1  # never queue records behind a stalled link
            return
        f, s, r = self._components
        link.writer.write(record(b"f", f) + record(b"s", s) + record(b"r", r))
        self.stats.walk_records += 3

    def _write_head(self) -> None:
        pan, tilt = self._head
        if self._write("head", record(b"p", pan) + record(b"t", tilt)):
            self.stats.head_records += 2
            self._head_dirty = False

    async def _send_estop(self, line: str) -> None:
        self._write("estop", f"{line}\n".encode())

    async def _resend(self) -> None:
        """Resend the walk (all three components) and any head change, at a steady rate."""
        while True:
            self._write_walk()
            if self._head_dirty:
                self._write_head()
            await self.clock.sleep(self.resend_period)

    # -- receiving ------------------------------------------------------------------------------

    async def _hold(self, reader: asyncio.StreamReader) -> None:
        while await reader.read(1024):
            pass  # walk and head never answer; reading only notices the disconnect

    async def _read_estop(self, reader: asyncio.StreamReader) -> None:
        while line := await reader.readline():
            state = line.decode("latin-1").strip()
            if state in ("on", "off"):
                self._estopped = state == "on"
                self.stats.estop.append(state)
                self._estop_changed.set()

    async def _read_perception(self, reader: asyncio.StreamReader) -> None:
        while line := await reader.readline():
            try:
                data = json.loads(line)
                self._seen = tuple(Sighting(str(r), float(d), float(b)) for r, d, b in data["seen"])
                self.stats.perception_lines += 1
            except (ValueError, KeyError, TypeError):
                continue

    async def _read_worldstate(self, reader: asyncio.StreamReader) -> None:
        buf = bytearray()
        name = self.model.name
        expect = None if self.flavor == "2.4" else name
        while data := await reader.read(65536):
            buf += data
            while buf:
                try:
                    ws, used = decode_worldstate(buf, expect)
                except IncompleteError:
                    break
                except WorldStateError as exc:
                    self.stats.garbled += 1
                    if "model" in str(exc) and not bytes(buf).startswith(name.encode()):
                        raise RobotUnavailable(
                            f"AIBO {self.robot} at {self.host}: the robot reports {exc}; "
                            "configure the model it is (--aibo-model)"
                        ) from None
                    _log.warning("worldstate_garbled", robot=self.robot, error=str(exc))
                    nxt = bytes(buf).find(name.encode() + b"\0", 1)
                    del buf[: nxt if nxt > 0 else len(buf)]  # resynchronise on the next packet
                    continue
                del buf[:used]
                self.stats.worldstate_packets += 1
                self.stats.worldstate_bytes += used
                self._on_worldstate(ws)

    def _on_worldstate(self, ws: WorldState) -> None:
        t = ws.timestamp / 1000.0
        if not ws.model and self._ctl.flavor == "4.x":
            self._ctl.flavor = "2.4"  # format B: the 4.x menu names, but Tekkotsu 2.4's WorldState
        if self._last_ts is not None and not self._estopped:
            dt = max(0.0, (ws.timestamp - self._last_ts) / 1000.0)
            f, s, r = self.model.speeds.walk(*self._components)
            c, sn = math.cos(self._heading), math.sin(self._heading)
            self._x += (f * c - s * sn) * dt
            self._y += (f * sn + s * c) * dt
            self._heading = math.atan2(math.sin(self._heading + r * dt), math.cos(self._heading + r * dt))
        self._last_ts = ws.timestamp
        tilt, pan, third = ws.head(self.model)
        if self.vision is not None:
            self.vision.head_sample(ws.timestamp, tilt, pan, third)
            self._seen = self.vision.current(ws.timestamp)
        sensors = {f"sensor_{n}": v for n, v in zip(self.model.sensor_names, ws.sensors, strict=False)}
        sensors.update({f"button_{n}": v for n, v in zip(self.model.button_names, ws.buttons, strict=False)})
        self._latest = Reading(t, self._x, self._y, self._heading, pan, tilt, self._seen, sensors)
        self._fresh.set()


def _unit(v: float) -> float:
    if not math.isfinite(v):
        return 0.0
    return max(-1.0, min(1.0, v))
