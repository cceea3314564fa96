"""Player's XDR codec against frames captured between a Player+Stage server and Player's own C client."""

from __future__ import annotations

import math
import struct
from pathlib import Path

import pytest

from bite.errors import WireError
from bite.robots.player import xdr
from bite.robots.player.xdr import Header, Interf, Type


def _frames() -> dict[str, bytes]:
    out: dict[str, bytes] = {}
    name = ""
    for line in (Path(__file__).parent / "data" / "player-frames.txt").read_text().splitlines():
        if not line.strip() or line.startswith("#"):
            continue
        if not line[0].isspace():
            name, _, line = line.partition(":")
            out[name] = b""
        out[name] += bytes.fromhex(line.replace(" ", ""))
    return out


FRAMES = _frames()


def _split(frame: bytes) -> tuple[Header, bytes]:
    head = xdr.decode_header(frame[: xdr.HEADER_SIZE])
    body = frame[xdr.HEADER_SIZE :]
    assert head.size == len(body)
    return head, body


def test_banner_gives_the_version() -> None:
    """The 32-byte banner reads as Player's version; anything else is refused."""
    assert xdr.parse_banner(FRAMES["banner"]) == "3.1.1-dev"
    with pytest.raises(WireError, match="not a Player server"):
        xdr.parse_banner(b"SSH-2.0-OpenSSH_9.2p1".ljust(32, b"\0"))
    with pytest.raises(WireError, match="32"):
        xdr.parse_banner(FRAMES["banner"][:31])


def test_subscribe_request_is_byte_for_byte_libplayercs() -> None:
    """Our subscribe request equals the C client's, except its wall-clock timestamp."""
    cap = FRAMES["subscribe_req"]
    payload = xdr.encode_device_req(Interf.POSITION2D, 0)
    assert payload == cap[xdr.HEADER_SIZE :]
    ts = struct.unpack(">d", cap[24:32])[0]
    ours = xdr.encode_header(Header(Interf.PLAYER, 0, Type.REQ, xdr.PLAYER_REQ_DEV, ts, len(payload)))
    assert ours == cap[: xdr.HEADER_SIZE]


def test_subscribe_ack_decodes() -> None:
    """The server's grant: its address (port 6666), sim time 12.4, access OPEN, driver "stage"."""
    head, body = _split(FRAMES["subscribe_ack"])
    assert (head.interf, head.index, head.type, head.subtype) == (Interf.PLAYER, 0, Type.RESP_ACK, 3)
    assert head.robot == 6666 and head.host == 0x0100007F  # 127.0.0.1 as the server's memory holds it
    assert head.timestamp == pytest.approx(12.4)
    addr, access, name = xdr.decode_device_reply(body)
    assert (addr.interf, addr.index, addr.robot) == (Interf.POSITION2D, 0, 6666)
    assert access == xdr.OPEN_MODE
    assert name == "stage"


def test_cmd_vel_payload_is_byte_for_byte_libplayercs() -> None:
    """CMD_VEL 0.3 m/s, 0.2 rad/s encodes to the C client's 28 bytes."""
    head, body = _split(FRAMES["cmd_vel"])
    assert (head.interf, head.type, head.subtype) == (Interf.POSITION2D, Type.CMD, xdr.POSITION2D_CMD_VEL)
    assert xdr.encode_cmd_vel(0.3, 0.0, 0.2) == body


def test_position2d_state_decodes() -> None:
    """The first odometry after subscribing: pose in m and rad, at sim time 12.5, at rest."""
    head, body = _split(FRAMES["state"])
    assert (head.interf, head.type, head.subtype) == (Interf.POSITION2D, Type.DATA, xdr.POSITION2D_DATA_STATE)
    assert head.timestamp == 12.5
    s = xdr.decode_position2d(body)
    assert (s.px, s.py) == pytest.approx((-1.25, 2.165))
    assert s.pa == pytest.approx(-math.pi / 3, abs=1e-4)
    assert (s.vx, s.vy, s.va, s.stall) == (0.0, 0.0, 0.0, False)


def test_synch_header_is_read_past_its_garbage() -> None:
    """A SYNCH frames as type 5 with no payload, whatever its uninitialised seq says."""
    head, body = _split(FRAMES["synch"])
    assert (head.interf, head.type, head.subtype, body) == (Interf.PLAYER, Type.SYNCH, 1, b"")


def _laser(ranges: list[float], intensities: bytes = b"") -> bytes:
    head = FRAMES["laser_head"]
    n, k = len(ranges), len(intensities)
    pad = b"\0" * ((-k) % 4)
    return (
        head
        + struct.pack(f">II{n}f", n, n, *ranges)
        + struct.pack(">II", k, k)
        + intensities
        + pad
        + struct.pack(">I", 7)
    )


def test_laser_scan_with_and_without_intensities() -> None:
    """A laser scan decodes its header floats and ranges; 180 samples make Player's 756 and 936 bytes."""
    plain, lit = _laser([8.0] * 180), _laser([8.0] * 180, bytes(180))
    assert (len(plain), len(lit)) == (756, 936)
    for payload in (plain, lit):
        scan = xdr.decode_laser(payload)
        assert scan.min_angle == pytest.approx(-math.pi / 2)
        assert scan.resolution == pytest.approx(math.radians(1))
        assert scan.max_range == 8.0 and len(scan.ranges) == 180


def test_fiducials_decode_ids_and_robot_frame_positions() -> None:
    """Fiducial items are 100 bytes; the id and the pose's x, y, yaw are read, the uncertainty skipped."""
    item = lambda fid, x, y: struct.pack(">i6d6d", fid, x, y, 0, 0, 0, 0.5, *([math.nan] * 6))  # noqa: E731
    payload = struct.pack(">II", 2, 2) + item(1, 3.75, 2.17) + item(3, 3.75, -2.17)
    assert len(payload) == 8 + 200
    seen = xdr.decode_fiducials(payload)
    assert [(f.id, f.x, f.y, f.yaw) for f in seen] == [(1, 3.75, 2.17, 0.5), (3, 3.75, -2.17, 0.5)]


def test_ranger_and_blobs_decode() -> None:
    """Ranger ranges are doubles; a blob is 40 bytes, its colour 0x00RRGGBB, its id ignored."""
    assert xdr.decode_ranges(struct.pack(">II3d", 3, 3, 1.0, 2.0, 3.0)) == (1.0, 2.0, 3.0)
    blob = struct.pack(">IIIIIIIIIf", 0xDEADBEEF, 0x00FF0000, 156, 52, 30, 40, 60, 20, 40, 2.49)
    (b,) = xdr.decode_blobs(struct.pack(">IIII", 80, 60, 1, 1) + blob)
    assert (b.color, b.area, b.x, b.y) == (0xFF0000, 156, 52, 30)
    assert b.range == pytest.approx(2.49)
    assert xdr.decode_blobs(bytes(16)) == []  # Stage's empty message: width, height and counts all 0


def test_devlist_decodes_device_addresses() -> None:
    """DEVLIST's reply lists (host, port, interface, index) of 16 bytes each."""
    devs = [(1, 6666, Interf.POSITION2D, 0), (1, 6666, Interf.LASER, 0)]
    payload = struct.pack(">II", 2, 2) + b"".join(struct.pack(">IIII", *d) for d in devs)
    assert [(d.interf, d.index) for d in xdr.decode_devlist(payload)] == [(4, 0), (6, 0)]


@pytest.mark.parametrize(
    ("decoder", "payload"),
    [
        (xdr.decode_position2d, FRAMES["state"][40:-1]),
        (xdr.decode_position2d, FRAMES["state"][40:] + b"\0\0\0\0"),
        (xdr.decode_device_reply, FRAMES["subscribe_ack"][40:-4]),
        (xdr.decode_fiducials, struct.pack(">II", 1, 1) + bytes(99)),
        (xdr.decode_fiducials, struct.pack(">II", 2, 3) + bytes(300)),
        (xdr.decode_fiducials, struct.pack(">II", 10**9, 10**9)),
        (xdr.decode_laser, _laser([1.0, 2.0])[:-2]),
        (xdr.decode_laser, _laser([1.0]) + b"\0\0\0\0"),
        (xdr.decode_ranges, b"\0\0"),
        (xdr.decode_blobs, struct.pack(">IIII", 80, 60, 1, 1) + bytes(39)),
        (xdr.decode_geom, bytes(71)),
        (xdr.decode_devlist, struct.pack(">II", 1, 1)),
    ],
)
def test_bad_payloads_are_wire_errors(decoder: object, payload: bytes) -> None:
    """Short, long, inconsistent or absurd payloads raise WireError (never IndexError or struct.error)."""
    with pytest.raises(WireError):
        decoder(payload)  # type: ignore[operator]


def test_header_over_players_limit_is_refused() -> None:
    """A header announcing more than Player's 32 MiB limit cannot be framed: WireError."""
    bad = xdr.encode_header(Header(4, 0, Type.DATA, 1, 0.0, xdr.MAX_PAYLOAD + 1))
    with pytest.raises(WireError, match="limit"):
        xdr.decode_header(bad)
    with pytest.raises(WireError):
        xdr.decode_header(bad[:39])
