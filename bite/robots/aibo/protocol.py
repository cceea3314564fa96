"""The Tekkotsu remote-control protocol, byte by byte (see shared/reference/aibo-tekkotsu.md §2).

Little-endian everywhere, IEEE float32, uint32 counts. Walk (10050) and head (10052) take 5-byte
records: one command byte and a float32 in -1…1, never answered. E-stop (10053) takes lines ending
in ``\\n`` only. The Controller (10020) takes ``!select "<name>"`` lines and announces a server it
started with ``load\\n<class>\\n<name>\\n<port>\\n\\n``. WorldState (10031) pushes, about every 32 ms,
format A (Tekkotsu >= 4.0: model name, timestamp, frame, then four counted float arrays) or
format B (Tekkotsu 2.4: no name, no frame, positions of the PID joints only).
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass, field
from typing import Any

__all__ = [
    "FLAVORS",
    "MODELS",
    "PORTS",
    "Model",
    "Ports",
    "WorldState",
    "decode_worldstate",
    "encode_worldstate",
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


def menu_names(flavor: str) -> dict[str, str]:
    """The Controller menu item of each server, by Tekkotsu version (§2.3)."""
    if flavor == "5.x":
        return {"walk": "WalkController", "head": "HeadController", "estop": "EStopController",
                "worldstate": "World State Serializer"}  # fmt: skip
    return {"walk": "Walk Remote Control", "head": "Head Remote Control", "estop": "EStop Remote Control",
            "worldstate": "World State Serializer"}  # fmt: skip


GUI_CLASSES = {
    "walk": "org.tekkotsu.mon.WalkGUI",
    "head": "org.tekkotsu.mon.HeadPointGUI",
    "estop": "org.tekkotsu.mon.EStopGUI",
    "worldstate": "org.tekkotsu.mon.WorldStateJointsListener",
}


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
