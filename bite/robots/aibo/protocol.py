"""The Tekkotsu remote-control protocol, byte by byte (see docs/tekkotsu.md).

Little-endian everywhere, IEEE float32, uint32 counts. Walk (10050) and head (10052) take 5-byte
records: one command byte and a float32 in -1…1, never answered. E-stop (10053) takes lines ending
in ``\\n`` only. The Controller (10020) takes ``!select "<name>"`` lines and announces a server it
started with ``load\\n<class>\\n<instance>\\n<port>\\n<args>\\n``, where the instance is the window's
name (``WalkGUI``, ``HeadPointGUI``, ``org.tekkotsu.mon.WorldStateRecordGUI``), not the menu item's.
WorldState (10031) pushes one packet per 32 ms sensor frame, format A (Tekkotsu >= 4.0: model
name, timestamp, frame, then four counted float arrays) or format B (Tekkotsu 2.4: no name, no
frame, positions of the PID joints only); the PID gains go out on 10032 with each of them.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass, field
from typing import Any

__all__ = [
    "FLAVORS",
    "GUIS",
    "MODELS",
    "PORTS",
    "SERVER_CLASSES",
    "SPEEDS",
    "Model",
    "Ports",
    "Speeds",
    "WorldState",
    "decode_worldstate",
    "encode_pids",
    "encode_worldstate",
    "load_names",
    "menu_names",
    "record",
]

FLAVORS = ("2.4", "4.x", "5.x")
_REC = struct.Struct("<cf")


@dataclass(frozen=True)
class Ports:
    """Tekkotsu's server ports (configurable on a real stick in tekkotsu.xml)."""

    controller: int = 10020
    walk: int = 10050
    head: int = 10052
    estop: int = 10053
    worldstate: int = 10031
    pids: int = 10032
    console: int = 10001
    perception: int = 10090  # the simulator's stand-in for the camera; not a Tekkotsu port

    def shifted(self, offset: int) -> Ports:
        """Every port moved by ``offset`` (to run beside something holding the defaults)."""
        return Ports(**{k: v + offset for k, v in self.__dict__.items()})


PORTS = Ports()


@dataclass(frozen=True)
class Speeds:
    """How fast a robot walks and turns its head under Tekkotsu's default configuration.

    Walk: ``max_vel`` of the walk file Tekkotsu loads by default (``motion.walk`` = walk.prm in
    tekkotsu.xml, decoded by CMPackWalkMC), not CMPackWalkMC's constructor defaults (180/140 mm/s,
    1.8 rad/s), which apply only when no file loads. Reverse has its own limit (WalkController
    scales ``dx`` by ``forward`` when positive, else by ``reverse``). Head: ``motion.max_head_*_speed``.
    """

    forward: float = 160.0  # mm/s at f=+1
    reverse: float = 156.0  # mm/s at f=-1
    strafe: float = 103.0  # mm/s at s=±1
    turn: float = 2.03  # rad/s at r=±1
    tilt: float = 3.18523  # rad/s
    pan: float = 5.7814
    roll: float = 5.7814  # the ERS-7's nod

    def walk(self, f: float, s: float, r: float) -> tuple[float, float, float]:
        """Body velocity (mm/s, mm/s, rad/s) for normalised walk components, as WalkController scales them."""
        return (f * (self.forward if f > 0 else self.reverse), s * self.strafe, r * self.turn)

    def normalise(self, forward: float, strafe: float, turn: float) -> tuple[float, float, float]:
        """The normalised components that ask for a body velocity (the inverse of :meth:`walk`)."""
        return (forward / (self.forward if forward > 0 else self.reverse), strafe / self.strafe, turn / self.turn)


SPEEDS = Speeds()  # one walk.prm (data/motion/aibo, every ERS model) and one tekkotsu.xml for all models


@dataclass(frozen=True)
class Model:
    """What a model sends and how its head moves (§2.5, §2.7)."""

    name: str
    outputs: int
    sensors: int
    buttons: int
    pid_joints: int
    head_offset: int  # index of head tilt among outputs; pan +1, roll/nod +2
    tilt: tuple[float, float]  # radians (min, max)
    pan: tuple[float, float]
    roll: tuple[float, float]
    sensor_names: tuple[str, ...] = ()
    button_names: tuple[str, ...] = ()
    speeds: Speeds = SPEEDS

    @property
    def packet_bytes(self) -> int:
        """Size of a format-A WorldState packet."""
        name = len(self.name) + 1
        return name + 8 + 16 + 4 * (self.outputs + self.sensors + self.buttons + self.pid_joints)


def _deg(lo: float, hi: float) -> tuple[float, float]:
    return (math.radians(lo), math.radians(hi))


_ERS2XX_SENSORS = (
    "IRDist", "BAccel", "LAccel", "DAccel", "Thermo",
    "PowerRemain", "PowerThermo", "PowerCapacity", "PowerVoltage", "PowerCurrent",
)  # fmt: skip

MODELS: dict[str, Model] = {
    "ERS-7": Model(
        "ERS-7", 47, 11, 10, 18, 12, _deg(-75, 0), _deg(-88, 88), _deg(-15, 45),
        ("NearIRDist", "FarIRDist", "ChestIRDist", "BAccel", "LAccel", "DAccel",
         "PowerRemain", "PowerThermo", "PowerCapacity", "PowerVoltage", "PowerCurrent"),
        ("LFrPaw", "RFrPaw", "LBkPaw", "RBkPaw", "ChinBut", "HeadBut",
         "FrontBackBut", "MiddleBackBut", "RearBackBut", "WirelessSw"),
    ),
    "ERS-210": Model(
        "ERS-210", 29, 10, 8, 18, 12, _deg(-82, 43), _deg(-89.6, 89.6), _deg(-29, 29), _ERS2XX_SENSORS,
        ("LFrPaw", "RFrPaw", "LBkPaw", "RBkPaw", "ChinBut", "BackBut", "HeadFrBut", "HeadBkBut"),
    ),
    "ERS-220": Model(
        "ERS-220", 35, 10, 11, 15, 12, _deg(-88.5, 43), _deg(-89.6, 89.6), _deg(-29, 29), _ERS2XX_SENSORS,
        ("LFrPaw", "RFrPaw", "LBkPaw", "RBkPaw", "ChinBut", "BackBut", "HeadFrBut", "HeadBkBut",
         "TailLeftBut", "TailCenterBut", "TailRightBut"),
    ),
}  # fmt: skip


SERVER_NAMES: dict[str, dict[str, str]] = {
    # 5.x: REGISTER_BEHAVIOR_MENU_OPT(<class>,"TekkotsuMon",...) names the item after the class
    "5.x": {"walk": "WalkController", "head": "HeadController", "estop": "EStopController",
            "worldstate": "World State Serializer"},
    # 4.x: StartupBehavior_SetupTekkotsuMon.cc; the e-stop item is named after its behavior
    "4.x": {"walk": "Walk Remote Control", "head": "Head Remote Control", "estop": "EStopControllerBehavior",
            "worldstate": "World State Serializer"},
    # 2.4: the names Pyro selects (the 2.4 server source is not public)
    "2.4": {"walk": "Walk Remote Control", "head": "Head Remote Control", "estop": "EStop Remote Control",
            "worldstate": "World State Serializer"},
}  # fmt: skip

SERVER_CLASSES: dict[str, dict[str, str]] = {
    "5.x": {"walk": "WalkController", "head": "HeadController", "estop": "EStopController",
            "worldstate": "WorldStateSerializerBehavior"},
    "4.x": {"walk": "WalkControllerBehavior", "head": "HeadPointControllerBehavior",
            "estop": "EStopControllerBehavior", "worldstate": "WorldStateSerializerBehavior"},
}  # fmt: skip
SERVER_CLASSES["2.4"] = SERVER_CLASSES["4.x"]

# the (Java class, instance name) each server announces with load/close; the same in 4.x and 5.x
GUIS: dict[str, tuple[str, str]] = {
    "walk": ("org.tekkotsu.mon.WalkGUI", "WalkGUI"),
    "head": ("org.tekkotsu.mon.HeadPointGUI", "HeadPointGUI"),
    "worldstate": ("org.tekkotsu.mon.WorldStateRecordGUI", "org.tekkotsu.mon.WorldStateRecordGUI"),
}


def menu_names(flavor: str) -> dict[str, str]:
    """The Controller menu item of each server (what ``!select`` takes), by Tekkotsu version."""
    return dict(SERVER_NAMES[flavor])


def load_names(server: str) -> frozenset[str]:
    """Every instance name a ``load``/``close`` of ``server`` may carry.

    Real Tekkotsu announces the window's name (``WalkGUI``…); simulators written before this one
    announced the menu item's name, so both are recognised.
    """
    return frozenset({GUIS[server][1], *(names[server] for names in SERVER_NAMES.values())})


def record(command: bytes, value: float) -> bytes:
    """One 5-byte walk or head record."""
    return _REC.pack(command, value)


def parse_records(buf: bytearray) -> list[tuple[bytes, float]]:
    """Take every whole 5-byte record off the front of ``buf`` (the rest stays for later)."""
    out = []
    n = len(buf) // 5
    for i in range(n):
        c, v = _REC.unpack_from(buf, 5 * i)
        out.append((c, v))
    del buf[: 5 * n]
    return out


@dataclass
class WorldState:
    """One decoded WorldState packet."""

    model: str  # "" in format B
    timestamp: int  # ms since boot
    frame: int  # 0 in format B
    outputs: list[float] = field(default_factory=list)  # format B: positions of the PID joints only
    sensors: list[float] = field(default_factory=list)
    buttons: list[float] = field(default_factory=list)
    duties: list[float] = field(default_factory=list)

    def head(self, model: Model) -> tuple[float, float, float]:
        """Head tilt, pan, roll/nod (radians) read from the joint positions."""
        i = model.head_offset
        if len(self.outputs) < i + 3:
            return (0.0, 0.0, 0.0)
        return (self.outputs[i], self.outputs[i + 1], self.outputs[i + 2])


def encode_pids(timestamp: int, pids: list[tuple[float, float, float]]) -> bytes:
    """One packet of the PID stream (10032): timestamp, NumPIDJoints, then P, I, D of each joint."""
    flat = [v for pid in pids for v in pid]
    return struct.pack(f"<II{len(flat)}f", timestamp, len(pids), *flat)


def encode_worldstate(ws: WorldState, flavor: str = "5.x") -> bytes:
    """The packet for ``ws`` in the flavor's format."""

    def arr(vals: list[float], counted: bool = True) -> bytes:
        head = struct.pack("<I", len(vals)) if counted else b""
        return head + struct.pack(f"<{len(vals)}f", *vals)

    if flavor == "2.4":
        return (
            struct.pack("<i", ws.timestamp)
            + arr(ws.outputs)
            + arr(ws.sensors)
            + arr(ws.buttons)
            + arr(ws.duties, counted=False)
        )
    return (
        ws.model.encode()
        + b"\0"
        + struct.pack("<II", ws.timestamp, ws.frame)
        + b"".join(arr(v) for v in (ws.outputs, ws.sensors, ws.buttons, ws.duties))
    )


class WorldStateError(ValueError):
    """A packet that does not decode (bad counts, wrong model, truncated)."""


_MAX_COUNT = 256


def decode_worldstate(data: bytes | bytearray | memoryview, expect_model: str | None = None) -> tuple[WorldState, int]:
    """Decode one packet at the start of ``data``; return it and the bytes it used.

    Format A is recognised by its ``ERS-`` prefix, else format B is assumed. Counts travel in
    band and are trusted only up to a sanity bound. Raises :class:`WorldStateError` on a packet
    that is malformed, of another model than ``expect_model``, or IndexError-free truncated (then
    ``IncompleteError``).
    """
    with memoryview(data) as buf:  # released on every exit, so callers may resize ``data``
        return _decode(buf, expect_model)


def _decode(buf: memoryview, expect_model: str | None) -> tuple[WorldState, int]:
    if bytes(buf[:4]) == b"ERS-":
        end = bytes(buf[:32]).find(b"\0")
        if end < 0:
            if len(buf) < 32:
                raise IncompleteError("model name")
            raise WorldStateError("model name is not terminated")
        model = bytes(buf[:end]).decode("ascii", "replace")
        if expect_model and model != expect_model:
            raise WorldStateError(f"model {model!r}, expected {expect_model!r}")
        ts, frame = _unpack(buf, end + 1, "<II")
        arrays, pos = _counted(buf, end + 9, 4)
        return WorldState(model, ts, frame, *arrays), pos
    (ts,) = _unpack(buf, 0, "<i")
    arrays, pos = _counted(buf, 4, 3)
    duties = list(_unpack(buf, pos, f"<{len(arrays[0])}f"))
    pos += 4 * len(arrays[0])
    return WorldState("", ts, 0, arrays[0], arrays[1], arrays[2], duties), pos


def _counted(buf: memoryview, pos: int, how_many: int) -> tuple[list[list[float]], int]:
    """``how_many`` float arrays, each after its uint32 count; the arrays and the end position."""
    arrays = []
    for _ in range(how_many):
        (n,) = _unpack(buf, pos, "<I")
        if n > _MAX_COUNT:
            raise WorldStateError(f"implausible count {n}")
        pos += 4
        arrays.append(list(_unpack(buf, pos, f"<{n}f")))
        pos += 4 * n
    return arrays, pos


class IncompleteError(WorldStateError):
    """More bytes are needed to decode the packet."""


def _unpack(buf: memoryview, pos: int, fmt: str) -> tuple[Any, ...]:
    size = struct.calcsize(fmt)
    if pos + size > len(buf):
        raise IncompleteError(fmt)
    return struct.unpack_from(fmt, buf, pos)
