"""Pure geometry of the ROS 2 driver: units, quaternions, and what a robot would see.

bite speaks millimetres, mm/s and radians; ROS speaks metres, m/s and quaternions (REP 103). These
functions are the only place the two meet, and they need no ROS installation.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

from ..driver import Sighting

__all__ = ["M", "Pose", "sightings", "wrap", "yaw", "yaw_quaternion"]

M = 1000.0  # millimetres in a metre


@dataclass(frozen=True, slots=True)
class Pose:
    """A planar pose in bite's units: mm, mm, rad (counter-clockwise from +x)."""

    x: float
    y: float
    heading: float


def wrap(a: float) -> float:
    """An angle in [-pi, pi)."""
    return (a + math.pi) % (2 * math.pi) - math.pi


def yaw(x: float, y: float, z: float, w: float) -> float:
    """The rotation about +z of the unit quaternion (x, y, z, w), in radians."""
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def yaw_quaternion(heading: float) -> tuple[float, float, float, float]:
    """The unit quaternion (x, y, z, w) of a rotation by ``heading`` about +z."""
    return 0.0, 0.0, math.sin(heading / 2.0), math.cos(heading / 2.0)


def sightings(me: Pose, others: Mapping[str, Pose], *, fov: float, sight: float) -> tuple[Sighting, ...]:
    """The teammates ``me`` would see: those within ``sight`` mm and inside the field of view
    ``fov`` (radians, full width, centred on the heading; 2 pi or more sees all round), sorted by
    robot id."""
    half = fov / 2.0
    out = []
    for robot in sorted(others):
        p = others[robot]
        dx, dy = p.x - me.x, p.y - me.y
        dist = math.hypot(dx, dy)
        bearing = wrap(math.atan2(dy, dx) - me.heading)
        if dist <= sight and (fov >= 2 * math.pi or abs(bearing) <= half):
            out.append(Sighting(robot, dist, bearing))
    return tuple(out)
