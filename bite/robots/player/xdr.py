"""Player 3.x's wire format: the 40-byte message header and the payloads bite reads and writes.

Everything is Sun XDR: big-endian, in 4-byte units. Small integers (``uint8``, ``bool``,
``uint16``) are widened to 4 bytes; doubles take 8. A variable-length array is written as the
struct's own ``*_count`` field (u32) followed by XDR's array, which repeats the count: **the count
appears twice**. A variable byte array is the count, then a u32 length, the bytes and zero padding
to 4. A fixed array has no count at all.

Decoders take the payload bytes and raise :class:`WireError` on anything short, inconsistent or
absurd; the client counts and drops such a frame (it never kills the connection). Payload fields
Player leaves uninitialised (the geometry's z, roll and height; a fiducial's uncertainty; a blob's
id) are read past, never trusted.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from typing import Any, ClassVar

from ...errors import WireError

__all__ = [
    "BANNER_SIZE",
    "HEADER_SIZE",
    "MAX_PAYLOAD",
    "Blob",
    "DevAddr",
    "Fiducial",
    "Header",
    "Interf",
    "LaserScan",
    "Position2dData",
    "Position2dGeom",
    "Type",
    "decode_blobs",
    "decode_device_reply",
    "decode_devlist",
    "decode_fiducials",
    "decode_geom",
    "decode_header",
    "decode_laser",
    "decode_position2d",
    "decode_ranges",
    "encode_cmd_vel",
    "encode_datamode",
    "encode_device_req",
    "encode_header",
    "encode_u32",
    "parse_banner",
]

BANNER_SIZE = 32
HEADER_SIZE = 40
MAX_PAYLOAD = 4 * 8 * 1024 * 1024  # PLAYERXDR_MAX_MESSAGE_SIZE
_MAX_ITEMS = 100_000  # no Player array bite reads comes near this; beyond it a count is garbage


class Interf:
    """Interface codes (the numeric prefix of Player's interface definition files)."""

    PLAYER = 1
    POSITION2D = 4
    LASER = 6
    BLOBFINDER = 7
    FIDUCIAL = 10
    SIMULATION = 31
    RANGER = 62

    NAMES: ClassVar[dict[int, str]] = {
        1: "player",
        4: "position2d",
        6: "laser",
        7: "blobfinder",
        10: "fiducial",
        31: "simulation",
        62: "ranger",
    }

    @classmethod
    def name(cls, code: int) -> str:
        return cls.NAMES.get(code, f"interface {code}")


class Type:
    """Message types."""

    DATA = 1
    CMD = 2
    REQ = 3
    RESP_ACK = 4
    SYNCH = 5
    RESP_NACK = 6


# subtypes bite uses
PLAYER_REQ_DEVLIST = 1
PLAYER_REQ_DEV = 3
PLAYER_REQ_DATA = 4
PLAYER_REQ_DATAMODE = 5
PLAYER_REQ_ADD_REPLACE_RULE = 10
DATAMODE_PUSH = 1
DATAMODE_PULL = 2
OPEN_MODE = 1
CLOSE_MODE = 2
ERROR_MODE = 3
POSITION2D_CMD_VEL = 1
POSITION2D_DATA_STATE = 1
POSITION2D_REQ_GET_GEOM = 1
POSITION2D_REQ_MOTOR_POWER = 2
LASER_DATA_SCAN = 1
RANGER_DATA_RANGE = 1
FIDUCIAL_DATA_SCAN = 1
BLOBFINDER_DATA_BLOBS = 1

_HEADER = struct.Struct(">IIIIIIdII")
_DEVADDR = struct.Struct(">IIII")
_U32 = struct.Struct(">I")
_CMD_VEL = struct.Struct(">dddI")
_POS_DATA = struct.Struct(">ddddddI")
_GEOM = struct.Struct(">9d")
_FIDUCIAL = struct.Struct(">i6d6d")
_LASER_HEAD = struct.Struct(">ffff")
_BLOB = struct.Struct(">IIIIIIIIIf")


@dataclass(frozen=True, slots=True)
class Header:
    """A message header. ``host`` and ``robot`` are the server's address and port (ignored when
    sent); ``size`` is the length of the XDR payload that follows."""

    interf: int
    index: int
    type: int
    subtype: int
    timestamp: float = 0.0
    size: int = 0
    host: int = 0
    robot: int = 0
    seq: int = 0


@dataclass(frozen=True, slots=True)
class DevAddr:
    """A device address: the server's host and port, an interface code and an index."""

    host: int
    robot: int
    interf: int
    index: int


@dataclass(frozen=True, slots=True)
class Position2dData:
    """Odometry (m, m, rad) and velocity (m/s, m/s, rad/s), with the stall flag."""

    px: float
    py: float
    pa: float
    vx: float
    vy: float
    va: float
    stall: bool


@dataclass(frozen=True, slots=True)
class Position2dGeom:
    """The robot's body: its offset on the robot (m, m, rad) and its footprint (width, length m)."""

    px: float
    py: float
    pyaw: float
    width: float
    length: float


@dataclass(frozen=True, slots=True)
class Fiducial:
    """A fiducial seen: its id and where, in the robot's frame (m forward, m left, relative yaw)."""

    id: int
    x: float
    y: float
    yaw: float


@dataclass(frozen=True, slots=True)
class LaserScan:
    """A planar scan: the first and last angles (rad), the step between samples and the ranges (m)."""

    min_angle: float
    max_angle: float
    resolution: float
    max_range: float
    ranges: tuple[float, ...]


@dataclass(frozen=True, slots=True)
class Blob:
    """A colour blob: its colour (0x00RRGGBB), area (pixels), centre in the image, range (m)."""

    color: int
    area: int
    x: int
    y: int
    range: float


def parse_banner(data: bytes) -> str:
    """The server's version from its 32-byte banner ("Player v.3.1.1-dev"); WireError if it is not one."""
    if len(data) != BANNER_SIZE:
        raise WireError(f"the banner is {len(data)} bytes, not {BANNER_SIZE}")
    text = data.split(b"\0", 1)[0].decode("ascii", "replace")
    if not text.startswith("Player v."):
        raise WireError(f"not a Player server (banner {text[:20]!r})")
    return text[len("Player v.") :]


def encode_header(h: Header) -> bytes:
    """The 40 header bytes."""
    return _HEADER.pack(h.host, h.robot, h.interf, h.index, h.type, h.subtype, h.timestamp, h.seq, h.size)


def decode_header(data: bytes) -> Header:
    """A header from exactly 40 bytes; WireError for a size over Player's own limit."""
    if len(data) != HEADER_SIZE:
        raise WireError(f"a header is {HEADER_SIZE} bytes, got {len(data)}")
    host, robot, interf, index, typ, subtype, ts, seq, size = _HEADER.unpack(data)
    if size > MAX_PAYLOAD:
        raise WireError(f"payload size {size} over Player's limit of {MAX_PAYLOAD}")
    return Header(interf, index, typ, subtype, ts, size, host, robot, seq)


def encode_u32(value: int) -> bytes:
    return _U32.pack(value)


def encode_datamode(mode: int) -> bytes:
    """REQ_DATAMODE's payload: 1 PUSH, 2 PULL."""
    return _U32.pack(mode)


def encode_device_req(interf: int, index: int, access: int = OPEN_MODE) -> bytes:
    """REQ_DEV (subscribe) payload, 28 bytes: the address, the access, an empty driver name."""
    return _DEVADDR.pack(0, 0, interf, index) + _U32.pack(access) + _U32.pack(0) + _U32.pack(0)


def encode_cmd_vel(px: float, py: float, pa: float, state: bool = True) -> bytes:
    """position2d CMD_VEL, 28 bytes: m/s forward, m/s left, rad/s, motors on."""
    return _CMD_VEL.pack(px, py, pa, 1 if state else 0)


class _Reader:
    """Walks a payload, raising WireError when it runs short."""

    __slots__ = ("data", "pos")

    def __init__(self, data: bytes) -> None:
        self.data = data
        self.pos = 0

    def take(self, n: int) -> bytes:
        end = self.pos + n
        if n < 0 or end > len(self.data):
            raise WireError(f"payload short: needed {end} bytes, have {len(self.data)}")
        out = self.data[self.pos : end]
        self.pos = end
        return out

    def u32(self) -> int:
        value: int = _U32.unpack(self.take(4))[0]
        return value

    def count(self) -> int:
        """A variable array's count, written twice: both must agree."""
        first, second = self.u32(), self.u32()
        if first != second:
            raise WireError(f"array counts disagree ({first} then {second})")
        if first > _MAX_ITEMS:
            raise WireError(f"array count {first} is not believable")
        return first

    def items(self, fmt: struct.Struct, n: int) -> list[tuple[Any, ...]]:
        raw = self.take(fmt.size * n)
        return [fmt.unpack_from(raw, i * fmt.size) for i in range(n)]

    def xdr_bytes(self) -> bytes:
        n = self.u32()
        if n > MAX_PAYLOAD:
            raise WireError(f"byte string of {n} bytes")
        out = self.take(n)
        self.take((-n) % 4)
        return out


def decode_devlist(payload: bytes) -> list[DevAddr]:
    """DEVLIST's reply: the devices on this connection's port."""
    r = _Reader(payload)
    n = r.count()
    return [DevAddr(*t) for t in r.items(_DEVADDR, n)]


def decode_device_reply(payload: bytes) -> tuple[DevAddr, int, str]:
    """REQ_DEV's reply: the address, the granted access (3 = error) and the driver's name."""
    r = _Reader(payload)
    addr = DevAddr(*_DEVADDR.unpack(r.take(16)))
    access = r.u32()
    count = r.u32()
    name = r.xdr_bytes()
    if len(name) != count:
        raise WireError(f"driver name counts disagree ({count} then {len(name)})")
    return addr, access, name.split(b"\0", 1)[0].decode("ascii", "replace")


def decode_position2d(payload: bytes) -> Position2dData:
    """DATA_STATE: 52 bytes."""
    if len(payload) != _POS_DATA.size:
        raise WireError(f"position2d state is {_POS_DATA.size} bytes, got {len(payload)}")
    px, py, pa, vx, vy, va, stall = _POS_DATA.unpack(payload)
    return Position2dData(px, py, pa, vx, vy, va, bool(stall))


def decode_geom(payload: bytes) -> Position2dGeom:
    """GET_GEOM's reply: 72 bytes; the fields Stage leaves uninitialised are skipped."""
    if len(payload) != _GEOM.size:
        raise WireError(f"position2d geometry is {_GEOM.size} bytes, got {len(payload)}")
    px, py, _pz, _roll, _pitch, pyaw, sw, sl, _sh = _GEOM.unpack(payload)
    return Position2dGeom(px, py, pyaw, sw, sl)


def decode_fiducials(payload: bytes) -> list[Fiducial]:
    """fiducial DATA_SCAN: each item is an id, its pose (6 doubles) and its uncertainty (ignored)."""
    r = _Reader(payload)
    n = r.count()
    out = []
    for t in r.items(_FIDUCIAL, n):
        fid, x, y, _z, _roll, _pitch, yaw = t[:7]
        out.append(Fiducial(int(fid), float(x), float(y), float(yaw)))
    _done(r)
    return out


def decode_laser(payload: bytes) -> LaserScan:
    """laser DATA_SCAN: four floats, the ranges (floats), the intensities (bytes), the scan id."""
    r = _Reader(payload)
    lo, hi, res, max_range = _LASER_HEAD.unpack(r.take(16))
    n = r.count()
    ranges = struct.unpack(f">{n}f", r.take(4 * n))
    count = r.u32()
    intens = r.xdr_bytes()
    if len(intens) != count:
        raise WireError(f"intensity counts disagree ({count} then {len(intens)})")
    r.u32()  # scan id
    _done(r)
    return LaserScan(lo, hi, res, max_range, ranges)


def decode_ranges(payload: bytes) -> tuple[float, ...]:
    """ranger DATA_RANGE: the ranges (doubles, m)."""
    r = _Reader(payload)
    n = r.count()
    out = struct.unpack(f">{n}d", r.take(8 * n))
    _done(r)
    return out


def decode_blobs(payload: bytes) -> list[Blob]:
    """blobfinder DATA_BLOBS: image width and height, then the blobs (their id is not set by Stage)."""
    r = _Reader(payload)
    r.take(8)  # width, height
    n = r.count()
    out = []
    for t in r.items(_BLOB, n):
        _id, color, area, x, y = t[:5]
        out.append(Blob(int(color), int(area), int(x), int(y), float(t[9])))
    _done(r)
    return out


def _done(r: _Reader) -> None:
    if r.pos != len(r.data):
        raise WireError(f"{len(r.data) - r.pos} bytes left over after the payload")
