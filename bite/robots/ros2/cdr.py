"""The two messages the driver reads and writes most, in their wire form (CDR), without rclpy.

Turning every ``nav_msgs/Odometry`` into a Python message object (two 36-double covariances
included) costs more CPU than everything else the driver does with it; an agent reads its own
odometry and each teammate's, 20 Hz or more each. So the driver subscribes to odometry *raw*
(rclpy hands over the serialized bytes) and reads the fields it uses straight from them, and
publishes ``geometry_msgs/Twist`` already serialized.

The layout is OMG CDR (version 1, as every ROS 2 middleware sends: Fast DDS, Cyclone DDS,
rmw_zenoh_cpp): a 4-byte encapsulation header (``00 01``: little-endian; ``00 00``: big-endian),
then the fields in order, each aligned to its size (at most 8) from the end of that header;
strings are a uint32 length counting the terminating NUL, then the bytes.
:func:`odometry` returns None for anything it cannot read (another encapsulation, a short
buffer), and the caller falls back to rclpy's own deserialisation.
"""

from __future__ import annotations

import struct

__all__ = ["OdometryFields", "odometry", "twist"]

OdometryFields = tuple[str, float, float, float, float, float, float, float, float, float]
"""frame_id, position x y (m), orientation x y z w, linear x (m/s), angular z (rad/s), stamp (s)."""

_HEADERS = {b"\x00\x01": "<", b"\x00\x00": ">"}
_TWIST_LE = struct.Struct("<6d")


def _string(buf: bytes, at: int, order: str) -> tuple[str, int]:
    at += -at % 4
    (n,) = struct.unpack_from(order + "I", buf, 4 + at)
    raw = buf[8 + at : 8 + at + n]
    if n == 0 or len(raw) != n:
        raise ValueError("short string")
    return raw[:-1].decode("utf-8", "replace"), at + 4 + n


def odometry(buf: bytes) -> OdometryFields | None:
    """The fields of a serialized ``nav_msgs/Odometry`` the driver uses, or None if unreadable."""
    order = _HEADERS.get(bytes(buf[:2]))
    if order is None:
        return None
    try:
        sec, nsec = struct.unpack_from(order + "iI", buf, 4)
        frame, at = _string(buf, 8, order)
        _child, at = _string(buf, at, order)
        at += -at % 8
        x, y, _z, qx, qy, qz, qw = struct.unpack_from(order + "7d", buf, 4 + at)
        at += 7 * 8 + 36 * 8  # pose, then its covariance
        vx, _vy, _vz, _wx, _wy, wz = struct.unpack_from(order + "6d", buf, 4 + at)
    except (struct.error, ValueError):
        return None
    return frame, x, y, qx, qy, qz, qw, vx, wz, sec + nsec * 1e-9


def twist(linear_x: float, angular_z: float) -> bytes:
    """A serialized ``geometry_msgs/Twist`` (little-endian CDR) with these two components."""
    return b"\x00\x01\x00\x00" + _TWIST_LE.pack(linear_x, 0.0, 0.0, 0.0, 0.0, angular_z)
