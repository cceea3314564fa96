"""A simulated AIBO that speaks Tekkotsu exactly as the real one does, quirks included.

Each :class:`SimAibo` listens on its own loopback address (127.0.1.1, 127.0.1.2, …) on Tekkotsu's
ports and drives one body of a shared :class:`~bite.robots.kinematic.KinematicWorld`. What it
reproduces on purpose (shared/reference/aibo-tekkotsu.md §9):

- only the Controller (10020), the e-stop (10053) and the console (10001) listen at boot; walk,
  head and WorldState listen after ``!select "<name>"`` (toggle, ``#`` when running, exact match,
  unknown names ignored) and a start-up delay, announced with ``load``; ``close`` when stopped;
- one client per port: while one is connected the port does not listen (a second connect is
  refused); it listens again when the client goes. The 5.x walk server instead stops itself when
  its client disconnects after having sent a command;
- walk and head take 5-byte records reassembled in a buffer shared across connections and never
  cleared: no resynchronisation; nothing is ever written back;
- every walk record re-arms a 3 s dead-man (world time) that zeroes the velocity but keeps the
  stored components; ``f``/``s``/``r`` recompute all three velocities; no clamping on input;
- the robot boots in e-stop; e-stop lines split on ``\\n`` only (``\\r`` is kept, so ``stop\\r`` is
  refused), the line buffer persists across connections, ``on``/``off`` are pushed on every change;
  while stopped, body and joints freeze but commands are still taken;
- WorldState is pushed about every 32 ms of world time from connect, format A (4.x, 5.x) or B
  (2.4), and dropped, never queued, when the client does not keep up;
- NaN and garbage never crash it: they are counted.

Its camera serves Tekkotsu's RawCam and SegCam streams, rendered from the world (camera.py).
Beside Tekkotsu it serves a ground-truth *perception feed* (port 10090), for tests and for
measuring the camera's error: one JSON line per WorldState tick with the bearing and distance of
each teammate in the head's view.
"""

from __future__ import annotations

import asyncio
import json
import math
import shlex
import socket
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

import structlog

from ..kinematic import KinematicWorld
from .camera import SimCamera
from .protocol import GUI_CLASSES, MODELS, PORTS, Ports, WorldState, encode_worldstate, menu_names, parse_records

__all__ = ["SimAibo", "SimCounters"]

_log = structlog.get_logger("bite.aibo.sim")
DEADMAN = 3.0
PUSH_PERIOD = 0.032
BUFFERED_PACKETS = 4


@dataclass
class SimCounters:
    """What a simulated AIBO received and did (for tests and the curious)."""

    walk_bytes: list[int] = field(default_factory=list)  # bytes received, per walk connection
    records: int = 0
    unknown: int = 0
    nan: int = 0
    estop_bad: list[str] = field(default_factory=list)
    controller_malformed: int = 0
    refused: dict[str, int] = field(default_factory=dict)
    pushed: int = 0
    dropped: int = 0
    deadman_fired: int = 0


class _Port:
    """One server port: listens, takes one client, stops listening until it goes (daemon)."""

    def __init__(
        self,
        sim: SimAibo,
        name: str,
        port: int,
        handler: Callable[[asyncio.StreamReader, asyncio.StreamWriter], object],
    ) -> None:
        self.sim = sim
        self.name = name
        self.port = port
        self.handler = handler
        self.server: asyncio.Server | None = None
        self.writer: asyncio.StreamWriter | None = None
        self.running = False
        self._handlers = 0
        self._tasks: set[asyncio.Task[object] | None] = set()
        self._idle = asyncio.Event()
        self._idle.set()

    async def listen(self) -> None:
        self.running = True
        await self._open()

    async def _open(self) -> None:
        if self.server is None and self.running:
            server = await asyncio.start_server(self._accept, self.sim.host, self.port, reuse_address=True)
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
            return  # the server stops itself from its own handler (5.x walk): nothing to wait for
        try:
            async with asyncio.timeout(2.0):
                await self._idle.wait()
        except TimeoutError:
            _log.warning("sim_port_handler_stuck", robot=self.sim.robot, port=self.name)

    def drop(self) -> None:
        """Cut the current client, as a wireless drop would."""
        if self.writer is not None:
            _abort(self.writer)
            self.writer = None

    async def _accept(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        if self.writer is not None or not self.running:
            self.sim.counters.refused[self.name] = self.sim.counters.refused.get(self.name, 0) + 1
            _abort(writer)
            return
        self.writer = writer
        self._handlers += 1
        me = asyncio.current_task()
        self._tasks.add(me)
        self._idle.clear()
        if self.server is not None:  # one client per port: stop listening while it is here
            self.server.close()
            self.server = None
        try:
            await self.handler(reader, writer)  # type: ignore[misc]
        except (ConnectionError, asyncio.IncompleteReadError):
            pass
        finally:
            if self.writer is writer:
                self.writer = None
            _abort(writer)
            try:
                await self.sim._client_gone(self)
                await self._open()
            finally:
                self._tasks.discard(me)
                self._handlers -= 1
                if not self._handlers:
                    self._idle.set()


def _abort(writer: asyncio.StreamWriter) -> None:
    transport = writer.transport
    if not transport.is_closing():
        transport.abort()


class SimAibo:
    """One simulated robot (see the module docstring for what it reproduces)."""

    def __init__(
        self,
        world: KinematicWorld,
        robot: str,
        host: str,
        *,
        model: str = "ERS-7",
        flavor: str = "5.x",
        ports: Ports = PORTS,
        startup_delay: float = 0.2,
        autostart: bool = False,
        pose: tuple[float, float, float] = (0.0, 0.0, 0.0),
        markers: Mapping[str, str] | None = None,
    ) -> None:
        if model not in MODELS:
            raise ValueError(f"unknown model {model!r} (models: {', '.join(MODELS)})")
        self.world = world
        self.robot = robot
        self.host = host
        self.model = MODELS[model]
        self.flavor = flavor
        self.ports = ports
        self.startup_delay = startup_delay
        self.autostart = autostart
        self.body = world.body(robot, *pose)
        self.counters = SimCounters()
        self.estopped = True
        self.components = [0.0, 0.0, 0.0]  # f, s, r as last received
        self.velocity = (0.0, 0.0, 0.0)
        self.head_target = (0.0, 0.0, 0.0)  # tilt, pan, roll
        self.settings: dict[str, str] = {}
        self._walk_buf = bytearray()  # shared across connections, never cleared
        self._head_buf = bytearray()
        self._estop_buf = ""  # persists across connections
        self._walk_commands = 0
        self._last_record = -math.inf
        self._last_push = -math.inf
        self._boot = world.t
        self._frame = 0
        self._garble = 0
        self._names = menu_names(flavor)
        p = ports
        self._ports = {
            "controller": _Port(self, "controller", p.controller, self._controller),
            "estop": _Port(self, "estop", p.estop, self._estop),
            "console": _Port(self, "console", p.console, self._hold),
            "walk": _Port(self, "walk", p.walk, self._walk),
            "head": _Port(self, "head", p.head, self._head),
            "worldstate": _Port(self, "worldstate", p.worldstate, self._worldstate),
            "perception": _Port(self, "perception", p.perception, self._hold),
        }
        self._starting: set[str] = set()
        world.on_step(self._step)
        self.camera = SimCamera(  # RawCam and SegCam (camera.py); markers: robot -> colour name
            world, robot, host, model=model, flavor=flavor, markers=markers or {}, settings=self.settings,
            head=lambda: (self.body.tilt, self.body.pan, self.head_target[2]), announce=self._announce,
            port_offset=ports.controller - PORTS.controller,
        )  # fmt: skip

    # -- lifecycle ------------------------------------------------------------------------------

    async def start(self) -> None:
        """Boot: the servers that listen from the start do so (raises OSError if taken)."""
        for name in ("controller", "estop", "console", "perception"):
            await self._ports[name].listen()
        if self.autostart:
            for name in ("walk", "head", "worldstate"):
                await self._ports[name].listen()

    async def close(self) -> None:
        """Power off: every port closes."""
        for port in self._ports.values():
            await port.stop()
        await self.camera.close()
        self.body.cmd = (0.0, 0.0, 0.0)

    def drop_connections(self) -> None:
        """Cut every client at once (a wireless drop); servers keep their state."""
        for port in self._ports.values():
            port.drop()

    def press_back_twice(self) -> None:
        """The physical e-stop gesture: toggles the e-stop and pushes on/off."""
        self._set_estop(not self.estopped)

    def garble_next_worldstate(self, packets: int = 1) -> None:
        """Corrupt the next ``packets`` WorldState packets (for fault tests)."""
        self._garble = packets

    def running(self, server: str) -> bool:
        """True when ``server`` (walk, head, worldstate) is started."""
        return self._ports[server].running

    # -- Controller 10020 -------------------------------------------------------------------------

    async def _controller(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        while line := await reader.readline():
            text = line.decode("latin-1").rstrip("\n").removesuffix("\r")
            try:
                args = shlex.split(text)
            except ValueError:
                self.counters.controller_malformed += 1
                _log.info("controller_malformed", robot=self.robot, line=text)
                continue
            await self._command(args, writer)

    async def _command(self, args: list[str], writer: asyncio.StreamWriter) -> None:
        if not args:
            return
        if await self.camera.command(args):
            return
        cmd, rest = args[0], args[1:]
        if cmd == "!select" and rest:
            await self._select(rest[0])
            self._send(writer, self._refresh_block())
        elif cmd == "!refresh":
            self._send(writer, self._refresh_block())
        elif cmd == "!hello":
            self._send(writer, "hello\n1\n")
        elif cmd == "!set" and rest and "=" in rest[0]:
            key, _, value = rest[0].partition("=")
            self.settings[key] = value
        # !reset and anything else: no reply, as on the robot

    def _items(self) -> list[tuple[str, str]]:
        return [(k, ("#" if self._ports[k].running else "") + v) for k, v in self._names.items()]

    def _refresh_block(self) -> str:
        items = self._items()
        lines = ["refresh", "TekkotsuMon", str(len(items))]
        for _, title in items:
            lines += ["0", "0", title, ""]
        return "\n".join(lines) + "\n"

    async def _select(self, name: str) -> None:
        for server, title in self._items():
            if name != title:
                continue
            if server == "estop":
                self._set_estop(self.estopped)  # running from boot: toggling it only re-announces
                return
            if title.startswith("#"):
                await self._stop_server(server)
            elif server not in self._starting:
                self._starting.add(server)
                await asyncio.sleep(self.startup_delay / self.world.speed)
                self._starting.discard(server)
                await self._ports[server].listen()
                if server == "walk":
                    self._walk_commands = 0
                port = self._ports[server].port
                self._announce(f"load\n{GUI_CLASSES[server]}\n{self._names[server]}\n{port}\n\n")
            return

    async def _stop_server(self, server: str) -> None:
        await self._ports[server].stop()
        if server == "walk":
            self.components = [0.0, 0.0, 0.0]
            self.velocity = (0.0, 0.0, 0.0)
        self._announce(f"close\n{self._names[server]}\n")

    def _announce(self, text: str) -> None:
        w = self._ports["controller"].writer
        if w is not None:
            self._send(w, text)

    @staticmethod
    def _send(writer: asyncio.StreamWriter, text: str) -> None:
        if not writer.transport.is_closing():
            writer.write(text.encode("latin-1"))

    async def _client_gone(self, port: _Port) -> None:
        if port.name == "walk" and self.flavor == "5.x" and self._walk_commands > 0 and port.running:
            await self._stop_server("walk")  # 5.x: the walk server stops itself on disconnect

    # -- e-stop 10053 ---------------------------------------------------------------------------

    async def _estop(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        while data := await reader.read(256):
            for ch in data.decode("latin-1"):
                if ch != "\n":
                    self._estop_buf += ch
                    continue
                line, self._estop_buf = self._estop_buf, ""
                if line == "start":
                    self._set_estop(False)
                elif line == "stop":
                    self._set_estop(True)
                elif line == "refresh":
                    self._send(writer, "on\n" if self.estopped else "off\n")
                else:
                    self.counters.estop_bad.append(line)
                    _log.info("estop_bad_message", robot=self.robot, line=line)

    def _set_estop(self, stopped: bool) -> None:
        changed = stopped != self.estopped
        self.estopped = stopped
        if changed:
            w = self._ports["estop"].writer
            if w is not None:
                self._send(w, "on\n" if stopped else "off\n")

    # -- walk 10050 and head 10052 ----------------------------------------------------------------

    async def _walk(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        self.counters.walk_bytes.append(0)
        while data := await reader.read(4096):
            self.counters.walk_bytes[-1] += len(data)
            self._walk_buf += data
            for cmd, value in parse_records(self._walk_buf):
                self._walk_record(cmd, value)

    def _walk_record(self, cmd: bytes, value: float) -> None:
        self.counters.records += 1
        self._walk_commands += 1
        self._last_record = self.world.t  # every record re-arms the dead-man
        if math.isnan(value) or math.isinf(value):
            self.counters.nan += 1
        index = {b"f": 0, b"s": 1, b"r": 2}.get(cmd)
        if index is None:
            if not cmd.isdigit():
                self.counters.unknown += 1
            return
        self.components[index] = value
        lim = self.world.limits
        f, s, r = self.components
        self.velocity = (f * lim.forward, s * lim.strafe, r * lim.turn)

    async def _head(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        while data := await reader.read(4096):
            self._head_buf += data
            for cmd, value in parse_records(self._head_buf):
                self._head_record(cmd, value)

    def _head_record(self, cmd: bytes, value: float) -> None:
        if math.isnan(value) or math.isinf(value):
            self.counters.nan += 1
            return
        m = self.model
        ranges = {b"t": m.tilt, b"p": m.pan, b"r": m.roll}
        rng = ranges.get(cmd)
        if rng is None:
            self.counters.unknown += 1
            return
        angle = abs(value) * (rng[1] if value > 0 else rng[0])
        angle = max(rng[0], min(rng[1], angle))
        tilt, pan, roll = self.head_target
        self.head_target = {b"t": (angle, pan, roll), b"p": (tilt, angle, roll), b"r": (tilt, pan, angle)}[cmd]

    async def _hold(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        while await reader.read(4096):
            pass

    async def _worldstate(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        sock = writer.get_extra_info("socket")
        if sock is not None:  # the AIBO's send buffer holds about 4 packets: model it
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, BUFFERED_PACKETS * self.model.packet_bytes)
        self._last_push = -math.inf
        await self._hold(reader, writer)

    # -- every world step -----------------------------------------------------------------------

    def _step(self, t: float) -> None:
        if self.velocity != (0.0, 0.0, 0.0) and t - self._last_record > DEADMAN:
            self.velocity = (0.0, 0.0, 0.0)  # the stored components stay
            self.counters.deadman_fired += 1
        if self.estopped:
            self.body.cmd = (0.0, 0.0, 0.0)
            self.body.pan_cmd = self.body.pan
        else:
            self.body.cmd = tuple(0.0 if not math.isfinite(v) else v for v in self.velocity)  # type: ignore[assignment]
            self.body.pan_cmd = self.head_target[1]
            self.body.tilt = self.head_target[0]
        interval = max(PUSH_PERIOD, float(self.settings.get("main.worldState_interval", 0) or 0) / 1000.0)
        if t - self._last_push > 10 * interval:
            self._last_push = t - interval  # first push, or after a stall: do not replay history
        pushes = 0
        while t - self._last_push >= interval and pushes < 4:
            # keep the 32 ms cadence of world time (about 31 Hz) whatever the world's step
            self._last_push += interval
            pushes += 1
            self._push(t, perception=pushes == 1)

    def _push(self, t: float, *, perception: bool = True) -> None:
        ws = self._ports["worldstate"].writer
        pe = self._ports["perception"].writer if perception else None
        if ws is None and pe is None:
            return
        self._frame += 4
        if ws is not None:
            packet = self._packet(t)
            if self._garble:
                self._garble -= 1
                at = 4 if self.flavor == "2.4" else len(self.model.name) + 1 + 8  # the first count
                packet = packet[:at] + b"\xff\xff\xff\x7f" + packet[at + 4 :]
            if ws.transport.get_write_buffer_size() + len(packet) > BUFFERED_PACKETS * len(packet):
                self.counters.dropped += 1  # the client is slow: drop, never queue, never close
            else:
                ws.write(packet)
                self.counters.pushed += 1
        if pe is not None and pe.transport.get_write_buffer_size() < 4096:
            seen = [[s.robot, round(s.distance, 1), round(s.bearing, 4)] for s in self.world.sightings(self.robot)]
            pe.write((json.dumps({"t": int((t - self._boot) * 1000), "seen": seen}) + "\n").encode())

    def _packet(self, t: float) -> bytes:
        m = self.model
        outputs = [0.0] * m.outputs
        f, s, r = self.body.cmd
        gait = math.sin(t * 2 * math.pi * 2.0) * min(1.0, math.hypot(f, s) / 180.0 + abs(r) / 1.8) * 0.3
        for leg in range(4):
            outputs[3 * leg] = gait if leg % 2 == 0 else -gait
        outputs[m.head_offset] = self.body.tilt
        outputs[m.head_offset + 1] = self.body.pan
        outputs[m.head_offset + 2] = self.head_target[2]
        sensors = [0.0] * m.sensors
        ahead = self._ir_distance()
        if m.name == "ERS-7":
            sensors[0:3] = [min(500.0, ahead), min(1500.0, ahead), 900.0]
            sensors[3:6] = [0.0, 0.0, 9.81]
            sensors[6:11] = [0.8, 30.0, 2000.0, 8.2, -500.0]
        else:
            sensors[0] = min(900.0, ahead)
            sensors[3] = 9.81
            sensors[5:10] = [0.8, 30.0, 2000.0, 8.2, -500.0]
        ws = WorldState(
            m.name, int((t - self._boot) * 1000), self._frame, outputs, sensors, [0.0] * m.buttons, [0.0] * m.pid_joints
        )
        if self.flavor == "2.4":
            ws.outputs = outputs[: m.pid_joints]
        return encode_worldstate(ws, self.flavor)

    def _ir_distance(self) -> float:
        """Distance (mm) to the nearest robot within 15 degrees of where the head points."""
        best = 1500.0
        b = self.body
        for name, other in self.world.bodies.items():
            if name == self.robot:
                continue
            d = math.hypot(other.x - b.x, other.y - b.y)
            rel = math.atan2(other.y - b.y, other.x - b.x) - b.heading - b.pan
            rel = (rel + math.pi) % (2 * math.pi) - math.pi
            if abs(rel) < math.radians(15):
                best = min(best, d)
        return best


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
