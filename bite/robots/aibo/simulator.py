"""A simulated AIBO that speaks Tekkotsu exactly as the real one does, quirks included.

Each :class:`SimAibo` listens on its own loopback address (127.0.1.1, 127.0.1.2, …) on Tekkotsu's
ports and drives one body of a shared :class:`~bite.robots.kinematic.KinematicWorld`. What it
reproduces on purpose (docs/tekkotsu.md has the Tekkotsu sources behind each point):

- the Controller (10020) serves Tekkotsu's menu tree (:mod:`.menu`): ``Root Control`` with its
  submenus, TekkotsuMon holding the servers under the flavor's names; navigation, ``!root``,
  ``!dump_stack``, a ``!hello`` count that grows, and ``load``/``close`` with the windows' names;
- the console (10001) takes the same commands and prints the menus as text while no GUI is
  connected (``consoleMode`` controller);
- only the Controller, the e-stop (10053) and the console (10001) listen at boot; walk, head and
  WorldState (with the PID stream, 10032) listen once switched on in the menu; stopping the e-stop
  item closes 10053;
- one client per port (:mod:`.daemon`). The 5.x walk server checks its client every 500 ms once it
  has had a command, and stops itself when the client is gone;
- walk and head take 5-byte records reassembled in a buffer shared across connections and never
  cleared; every walk record re-arms a 3 s dead-man (world time) that zeroes the velocity but keeps
  the stored components; walk speeds and head slew rates are the model's :class:`~.protocol.Speeds`;
- the robot boots in e-stop; e-stop lines split on ``\\n`` only, the line buffer persists across
  connections, ``on``/``off`` are pushed on every change; while stopped, the body and every head
  joint freeze, but commands are still taken;
- WorldState: one packet per 32 ms sensor frame of world time since boot, strictly increasing
  timestamps and frame numbers (+4 per packet), ``main.worldState_interval`` skipping frames as
  Tekkotsu does; dropped, never queued, when the client does not keep up;
- NaN and garbage never crash it: they are counted.

Its camera serves Tekkotsu's RawCam and SegCam streams, rendered from the world (camera.py).
Beside Tekkotsu it serves a ground-truth *perception feed* (port 10090), for tests and for
measuring the camera's error: one JSON line per WorldState tick with the bearing and distance of
each teammate in the head's view.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import math
import socket
from collections.abc import Awaitable, Callable, Mapping
from dataclasses import dataclass, field
from functools import partial

import structlog

from ..kinematic import KinematicWorld
from .camera import SimCamera
from .daemon import DaemonPort, loopback_host, port_free
from .menu import Control, Menu, Server
from .protocol import (
    GUIS,
    MODELS,
    PORTS,
    SERVER_CLASSES,
    Ports,
    WorldState,
    encode_pids,
    encode_worldstate,
    menu_names,
    parse_records,
)

__all__ = ["VISION_NAMES", "SimAibo", "SimCounters", "loopback_host", "port_free"]

_log = structlog.get_logger("bite.aibo.sim")
DEADMAN = 3.0
COMM_CHECK = 0.5  # 5.x WalkController: TIMER_COMM_CHECK
FRAME = 0.032  # one sensor frame: 4 OPEN-R frames of 8 ms
FRAMES_PER_PACKET = 4
BUFFERED_PACKETS = 4
PID_GAINS = (0.0, 0.0, 0.0)
ROOT_MENUS = (
    ("User Behaviors", "Behaviors written by YOU!"),
    ("Framework Demos", "Behaviors provided with the framework to demonstrate various features"),
    ("Background Behaviors", "Background daemons and monitors"),
    ("TekkotsuMon", "Servers for GUIs"),
    ("Status Reports", "Displays information about the runtime environment on the console"),
    ("File Access", "Access/load files on the memory stick"),
    ("Vision Pipeline", "Start/Stop stages of the vision pipeline"),
)
# Where the camera servers sit in TekkotsuMon, by flavor (filled by :meth:`SimAibo.attach_server`)
VISION_NAMES = {
    "5.x": {"rawcam": "RawCam", "segcam": "SegCam"},
    "4.x": {"rawcam": "Raw Cam Server", "segcam": "Seg Cam Server"},
    "2.4": {"rawcam": "Raw Cam Server", "segcam": "Seg Cam Server"},
}
# TekkotsuMon's order: 5.x sorts the registered names (a std::map); 4.x lists them by hand
MON_ORDER = {
    "5.x": ("estop", "head", "rawcam", "segcam", "walk", "worldstate"),
    "4.x": ("head", "walk", "estop", "worldstate", "rawcam", "segcam"),
}
MON_ORDER["2.4"] = MON_ORDER["4.x"]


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
    pids_pushed: int = 0
    skipped_frames: int = 0  # sensor frames lost because a world step came late
    deadman_fired: int = 0
    comm_checks: int = 0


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
        if flavor not in MON_ORDER:
            raise ValueError(f"unknown Tekkotsu flavor {flavor!r} (flavors: {', '.join(MON_ORDER)})")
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
        self.head_target = (0.0, 0.0, 0.0)  # tilt, pan, roll/nod
        self.joints = [self.body.tilt, self.body.pan, 0.0]  # where the head joints are
        self.settings: dict[str, str] = {}
        self._walk_buf = bytearray()  # shared across connections, never cleared
        self._head_buf = bytearray()
        self._estop_buf = ""  # persists across connections
        self._walk_commands = 0
        self._last_record = -math.inf
        self._comm_check: float | None = None
        self._boot = world.t
        self._joints_t = world.t  # the head joints have moved up to this world time
        self._frame = -1  # the last sensor frame handled (frames count from boot)
        self._last_sent = 0  # ms; WorldStateSerializer's lastProcessedTime
        self._garble = 0
        self._tg: asyncio.TaskGroup | None = None
        p = ports
        self._ports = {
            name: DaemonPort(host, name, port, handler, refused=self._refused, gone=self._client_gone)
            for name, port, handler in (
                ("controller", p.controller, self._controller),
                ("estop", p.estop, self._estop),
                ("console", p.console, self._console),
                ("walk", p.walk, self._walk),
                ("head", p.head, self._head),
                ("worldstate", p.worldstate, self._worldstate),
                ("pids", p.pids, self._hold),
                ("perception", p.perception, self._hold),
            )
        }
        self.servers: dict[str, Server] = {}
        self._mon = Control("TekkotsuMon", "Servers for GUIs")
        self.menu = Menu(
            self._build_root(),
            self._announce,
            self._configure,
            console=self._print,
            gui_connected=lambda: self._ports["controller"].writer is not None,
        )
        for name in ("walk", "head", "worldstate", "estop"):
            self.servers[name] = self._server(name)
        self._layout()
        world.on_step(self._step)
        self.camera = SimCamera(  # RawCam and SegCam (camera.py); markers: robot -> colour name
            world, robot, host, model=model, flavor=flavor, markers=markers or {}, settings=self.settings,
            head=lambda: (self.joints[0], self.joints[1], self.joints[2]), announce=self._announce,
            port_offset=ports.controller - PORTS.controller,
        )  # fmt: skip
        for kind, stream in (("rawcam", "raw"), ("segcam", "seg")):  # the menu's vision slots
            self.attach_server(
                kind,
                partial(self.camera.start, stream),
                partial(self.camera.stop, stream),
                port=self.camera.default_port(stream),
                gui=None,  # the camera announces its own window: its port and transport come from !set
            )

    # -- the menu -------------------------------------------------------------------------------

    def _build_root(self) -> Control:
        root = Control("Root Control")
        for name, desc in ROOT_MENUS:
            root.slots.append(self._mon if name == "TekkotsuMon" else Control(name, desc))
        return root

    def _server(self, name: str) -> Server:
        names, classes = menu_names(self.flavor), SERVER_CLASSES[self.flavor]
        port = getattr(self.ports, name)
        ports = [self._ports[name]] + ([self._ports["pids"]] if name == "worldstate" else [])

        async def start() -> None:
            if name != "estop":
                await asyncio.sleep(self.startup_delay / self.world.speed)
            for p in ports:
                await p.listen()
            if name == "walk":
                self._walk_commands = 0
                self._comm_check = None

        async def stop() -> None:
            for p in ports:
                await p.stop()
            if name == "walk":
                self.components = [0.0, 0.0, 0.0]
                self.velocity = (0.0, 0.0, 0.0)
                self._comm_check = None

        desc = f"Listens to {name} commands coming in from port {port}"
        if name == "worldstate":
            desc = f"Sends sensor information to port {port} and current pid values to port {self.ports.pids}"
        return Server(
            names[name],
            desc,
            start,
            stop,
            port=port,
            gui=GUIS.get(name),
            klass=classes[name],
            retained=name == "estop" and self.flavor == "4.x",  # 4.x builds its e-stop item around a live behavior
        )

    def attach_server(
        self,
        kind: str,
        start: Callable[[], Awaitable[None]],
        stop: Callable[[], Awaitable[None]],
        *,
        port: int,
        gui: tuple[str, str] | None,
        description: str = "",
        args: tuple[str, ...] = (),
    ) -> Server:
        """Put a vision server (``rawcam``/``segcam``) in its TekkotsuMon slot, under the flavor's name.

        This is the place kept for the camera servers: ``start`` and ``stop`` are awaited when the
        item toggles, and the menu announces ``load``/``close`` of ``gui`` (class, instance) itself.
        """
        name = VISION_NAMES[self.flavor][kind]
        item = Server(name, description or f"Streams camera images to port {port}", start, stop, port=port, gui=gui,
                      args=args)  # fmt: skip
        self.servers[kind] = item
        self._layout()
        return item

    def _layout(self) -> None:
        self._mon.slots = [self.servers[k] for k in MON_ORDER[self.flavor] if k in self.servers]
        for item in self.servers.values():
            item.announce = self._announce

    def _configure(self, key: str, value: str) -> None:
        self.settings[key] = value

    def _announce(self, text: str) -> None:
        w = self._ports["controller"].writer
        if w is not None:
            self._send(w, text)

    @staticmethod
    def _send(writer: asyncio.StreamWriter, text: str) -> None:
        if not writer.transport.is_closing():
            writer.write(text.encode("latin-1"))

    # -- lifecycle ------------------------------------------------------------------------------

    async def start(self) -> None:
        """Boot: the servers that listen from the start do so (raises OSError if taken)."""
        self._tg = asyncio.TaskGroup()
        await self._tg.__aenter__()  # exited in close(): the 5.x walk's self-stop runs in it
        for name in ("controller", "console", "perception"):
            await self._ports[name].listen()
        await self.servers["estop"].turn_on()  # BEH_START: running from boot
        if self.autostart:
            for name in ("walk", "head", "worldstate"):
                await self.servers[name].turn_on()

    async def close(self) -> None:
        """Power off: every port closes."""
        for port in self._ports.values():
            await port.stop()
        await self.camera.close()
        self.body.cmd = (0.0, 0.0, 0.0)
        if self._tg is not None:
            tg, self._tg = self._tg, None
            with contextlib.suppress(BaseExceptionGroup):
                await tg.__aexit__(None, None, None)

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
        """True when ``server`` (walk, head, worldstate, estop, or an attached one) is started."""
        return self.servers[server].running

    @property
    def last_command_at(self) -> float:
        """World time of the last walk record (what re-arms the dead-man and the 5.x check)."""
        return self._last_record

    def connections(self, port: str) -> int:
        """How many clients ``port`` (walk, worldstate, …) has accepted so far."""
        return self._ports[port].clients

    def _refused(self, name: str) -> None:
        self.counters.refused[name] = self.counters.refused.get(name, 0) + 1

    # -- Controller 10020 -------------------------------------------------------------------------

    async def _controller(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        while line := await reader.readline():
            text = line.decode("latin-1").rstrip("\n").removesuffix("\r")
            if not text:
                continue
            try:
                await self.menu.take_line(text)
            except ValueError:
                self.counters.controller_malformed += 1

    async def _console(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        """Port 10001 in ``consoleMode`` controller: lines are Controller commands, menus print as text."""
        await self._controller(reader, writer)

    def _print(self, text: str) -> None:
        w = self._ports["console"].writer
        if w is not None:
            self._send(w, text)

    async def _client_gone(self, port: DaemonPort) -> None:
        """A client left; the daemon listens again (the 5.x walk's check may stop it later)."""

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
        if self.flavor == "5.x":
            self._comm_check = self.world.t + COMM_CHECK  # and the 500 ms connection check
        if math.isnan(value) or math.isinf(value):
            self.counters.nan += 1
        index = {b"f": 0, b"s": 1, b"r": 2}.get(cmd)
        if index is None:
            if not cmd.isdigit():
                self.counters.unknown += 1
            return
        self.components[index] = value
        self.velocity = self.model.speeds.walk(*self.components)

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
        await self._hold(reader, writer)

    # -- every world step -----------------------------------------------------------------------

    def _step(self, t: float) -> None:
        if self.velocity != (0.0, 0.0, 0.0) and t - self._last_record > DEADMAN:
            self.velocity = (0.0, 0.0, 0.0)  # the stored components stay
            self.counters.deadman_fired += 1
        if self._comm_check is not None and t >= self._comm_check:
            self._check_walk_client(t)
        if self.estopped:  # EmergencyStopMC holds every joint where it is
            self.body.cmd = (0.0, 0.0, 0.0)
        else:
            self.body.cmd = tuple(0.0 if not math.isfinite(v) else v for v in self.velocity)  # type: ignore[assignment]
        frame = int((t - self._boot) / FRAME + 1e-9)
        if frame > self._frame:
            first = max(self._frame + 1, frame - BUFFERED_PACKETS + 1)  # a stall loses the older frames
            self.counters.skipped_frames += first - self._frame - 1
            for k in range(first, frame + 1):
                self._move_head(self._boot + k * FRAME)  # each packet shows the joints at its own time
                self._sensor_frame(k, t)
            self._frame = frame
        self._move_head(t)
        self._perceive(t)

    def _move_head(self, until: float) -> None:
        """Slew the head joints toward their targets at the model's speeds, up to world time ``until``."""
        dt, self._joints_t = until - self._joints_t, max(self._joints_t, until)
        if dt > 0 and not self.estopped:
            sp = self.model.speeds
            for i, rate in enumerate((sp.tilt, sp.pan, sp.roll)):
                delta = self.head_target[i] - self.joints[i]
                self.joints[i] += max(-rate * dt, min(rate * dt, delta))
        self.body.tilt, self.body.pan = self.joints[0], self.joints[1]
        self.body.pan_cmd = self.body.pan  # the head moves at Tekkotsu's speeds, not the world's

    def _check_walk_client(self, t: float) -> None:
        """5.x WalkController's TIMER_COMM_CHECK: stop when the client is gone, else check again later."""
        self.counters.comm_checks += 1
        walk = self.servers["walk"]
        if self._ports["walk"].writer is None and walk.running and self._tg is not None:
            self._comm_check = None
            self._tg.create_task(walk.turn_off(), name=f"sim:{self.robot}:walk-stop")
        else:
            self._comm_check = t + COMM_CHECK

    def _sensor_frame(self, k: int, t: float) -> None:
        """One sensor frame: WorldState and PIDs go out unless the interval throttle skips it."""
        ts = round(k * FRAME * 1000)
        interval = float(self.settings.get("main.worldState_interval", 0) or 0)
        if ts - self._last_sent < interval:
            return
        ws = self._ports["worldstate"].writer
        pids = self._ports["pids"].writer
        if ws is None and pids is None:
            return
        self._last_sent = ts
        if ws is not None:
            packet = self._packet(k, t)
            if self._garble:
                self._garble -= 1
                at = 4 if self.flavor == "2.4" else len(self.model.name) + 1 + 8  # the first count
                packet = packet[:at] + b"\xff\xff\xff\x7f" + packet[at + 4 :]
            if ws.transport.get_write_buffer_size() + len(packet) > BUFFERED_PACKETS * len(packet):
                self.counters.dropped += 1  # the client is slow: drop, never queue, never close
            else:
                ws.write(packet)
                self.counters.pushed += 1
        if pids is not None:
            packet = encode_pids(ts, [PID_GAINS] * self.model.pid_joints)
            if pids.transport.get_write_buffer_size() <= (BUFFERED_PACKETS - 1) * len(packet):
                pids.write(packet)
                self.counters.pids_pushed += 1

    def _perceive(self, t: float) -> None:
        pe = self._ports["perception"].writer
        if pe is not None and pe.transport.get_write_buffer_size() < 4096:
            seen = [[s.robot, round(s.distance, 1), round(s.bearing, 4)] for s in self.world.sightings(self.robot)]
            pe.write((json.dumps({"t": int((t - self._boot) * 1000), "seen": seen}) + "\n").encode())

    def _packet(self, k: int, t: float) -> bytes:
        m = self.model
        outputs = [0.0] * m.outputs
        f, s, r = self.body.cmd
        sp = m.speeds
        gait = math.sin(t * 2 * math.pi * 2.0) * min(1.0, math.hypot(f, s) / sp.forward + abs(r) / sp.turn) * 0.3
        for leg in range(4):
            outputs[3 * leg] = gait if leg % 2 == 0 else -gait
        outputs[m.head_offset : m.head_offset + 3] = self.joints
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
        ts = round(k * FRAME * 1000)
        frame = k * FRAMES_PER_PACKET
        ws = WorldState(m.name, ts, frame, outputs, sensors, [0.0] * m.buttons, [0.0] * m.pid_joints)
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
