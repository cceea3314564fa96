"""Render what an AIBO's camera sees of the shared 2D world: teammates' coloured marker bands.

Each teammate wears a :class:`~.camgeom.Marker`, a band of its colour around its body axis. A pixel
shows a marker when its ray (pinhole model, :mod:`.camgeom`) meets the band's outer surface within
the band's height; the nearest hit wins, so a teammate hides the one behind it. Everything else is
background (colour index 0: floor, walls and the teammates' uncoloured bodies). Only the pixels in
each marker's projected bounding box are tested, vectorised with numpy.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from .camgeom import COLORS, MARKER, CameraSpec, Marker, Pose, camera_pose, rgb_to_yuv

__all__ = ["Target", "colorize", "palette", "render"]


@dataclass(frozen=True)
class Target:
    """A teammate to draw: its position relative to the observer (body frame, mm) and colour index."""

    x: float
    y: float
    index: int


def palette() -> list[tuple[int, int, int]]:
    """The colour table SegCam sends (default.col's display colours, by index)."""
    table = [(0, 0, 0)] * (max(i for i, _ in COLORS.values()) + 1)
    for i, rgb in COLORS.values():
        table[i] = rgb
    return table


def targets_in_body(observer: tuple[float, float, float], others: Iterable[tuple[float, float, int]]) -> list[Target]:
    """Teammates at world positions ``(x, y, colour index)`` as seen from the observer's pose."""
    ox, oy, heading = observer
    c, s = math.cos(heading), math.sin(heading)
    out = []
    for x, y, index in others:
        dx, dy = x - ox, y - oy
        out.append(Target(c * dx + s * dy, -s * dx + c * dy, index))
    return out


def _rays(spec: CameraSpec, w: int, h: int) -> tuple[np.ndarray, np.ndarray]:
    y_range = spec.height / spec.width
    cols = ((2 * np.arange(w) + 1) / w - 1) * math.tan(spec.hfov / 2)
    rows = ((2 * np.arange(h) + 1) / w - y_range) * math.tan(spec.vfov / 2) / y_range
    return cols, rows


def _bbox(pose: Pose, t: Target, marker: Marker, floor: float, w: int, h: int) -> tuple[int, int, int, int] | None:
    pts = []
    for k in range(16):
        a = 2 * math.pi * k / 16
        for z in (marker.bottom - floor, marker.top - floor):
            q = pose.project((t.x + marker.radius * math.cos(a), t.y + marker.radius * math.sin(a), z), w)
            if q is None:
                return (0, 0, w, h)  # part of it behind the camera: test the whole image
            pts.append(q)
    c0 = max(0, math.floor(min(p[0] for p in pts)) - 1)
    c1 = min(w, math.ceil(max(p[0] for p in pts)) + 2)
    r0 = max(0, math.floor(min(p[1] for p in pts)) - 1)
    r1 = min(h, math.ceil(max(p[1] for p in pts)) + 2)
    if c0 >= c1 or r0 >= r1:
        return None
    return (c0, r0, c1, r1)


def render(
    spec: CameraSpec,
    head: tuple[float, float, float],
    targets: Iterable[Target],
    w: int,
    h: int,
    marker: Marker = MARKER,
) -> np.ndarray:
    """The colour-index image (rows x columns, uint8) of a ``w`` x ``h`` layer for head angles."""
    pose = camera_pose(spec, *head)
    image = np.zeros((h, w), np.uint8)
    depth = np.full((h, w), np.inf)
    cols, rows = _rays(spec, w, h)
    m = np.array(pose.M)
    ox, oy, oz = pose.p
    z0, z1 = marker.bottom - spec.floor, marker.top - spec.floor
    for t in targets:
        if math.hypot(t.x, t.y) <= marker.radius:
            continue
        box = _bbox(pose, t, marker, spec.floor, w, h)
        if box is None:
            continue
        c0, r0, c1, r1 = box
        rx, ry = np.meshgrid(cols[c0:c1], rows[r0:r1])
        dx = m[0, 0] * rx + m[0, 1] * ry + m[0, 2]  # body-frame direction of each pixel's ray (r_z = 1)
        dy = m[1, 0] * rx + m[1, 1] * ry + m[1, 2]
        dz = m[2, 0] * rx + m[2, 1] * ry + m[2, 2]
        ex, ey = ox - t.x, oy - t.y
        a = dx * dx + dy * dy
        b = 2 * (ex * dx + ey * dy)
        c = ex * ex + ey * ey - marker.radius**2
        disc = b * b - 4 * a * c
        with np.errstate(invalid="ignore", divide="ignore"):
            near = (-b - np.sqrt(disc)) / (2 * a)
        z = oz + near * dz
        hit = (disc >= 0) & (near > 0) & (z >= z0) & (z <= z1)
        view = depth[r0:r1, c0:c1]
        hit &= near < view
        view[hit] = near[hit]
        image[r0:r1, c0:c1][hit] = t.index
    return image


def colorize(image: np.ndarray, table: list[tuple[int, int, int]]) -> np.ndarray:
    """Camera Y, U, V planes (rows x columns x 3) of an index image, through Tekkotsu's RGB→YUV."""
    lut = np.array([rgb_to_yuv(*rgb) for rgb in table], np.uint8)
    out: np.ndarray = lut[image]
    return out
