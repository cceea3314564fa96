"""The AIBO camera's geometry: image layers, the pinhole ray model, and where the head puts the camera.

Frames (see docs/camera.md): the *body* frame is x forward, y left, z up, origin midway between the
leg rotors, ``floor`` mm above the ground when standing. The *camera* frame has z along the optical
axis, x to the right and y down (row 0 is the top). Image positions go through Tekkotsu's
generalized coordinates: both axes scaled by the width, ``x`` in -1…1 and ``y`` in
-``H/W``…``H/W``; a pixel ray is ``(xg·tan(HFOV/2), yg·tan(VFOV/2)/(H/W), 1)``.

Head kinematics are closed forms of Tekkotsu's kinematics files (ERS-7: tilt, pan, nod; ERS-2xx:
tilt, pan, roll). Markers are vertical cylinders of the teammate's colour around its body axis.
Only plain floats here: the renderer vectorises what it needs on top of :func:`camera_pose`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = [
    "CAMERAS",
    "COLORS",
    "MARKER",
    "CameraSpec",
    "Marker",
    "Pose",
    "camera_pose",
    "rgb_to_yuv",
]

Vec = tuple[float, float, float]
Mat = tuple[Vec, Vec, Vec]


@dataclass(frozen=True)
class CameraSpec:
    """One model's camera: field of view, full-layer resolution, frame rate, head chain, stance."""

    model: str
    hfov: float  # rad
    vfov: float  # rad
    width: int  # the "full" layer (layer 4, skip 1)
    height: int
    fps: float
    floor: float  # mm from the ground up to the body origin when standing
    chain: str  # "ers7" (tilt, pan, nod) or "ers2xx" (tilt, pan, roll)

    def layer_size(self, skip: int) -> tuple[int, int]:
        """Width and height of the layer ``5 - skip`` (skip 0 doubles the full layer)."""
        if skip <= 0:
            return self.width * 2, self.height * 2
        return self.width >> (skip - 1), self.height >> (skip - 1)


CAMERAS: dict[str, CameraSpec] = {
    "ERS-7": CameraSpec("ERS-7", math.radians(56.9), math.radians(45.2), 208, 160, 1000 / 33.35, 144.0, "ers7"),
    "ERS-210": CameraSpec("ERS-210", math.radians(57.6), math.radians(47.8), 176, 144, 25.0, 146.0, "ers2xx"),
    "ERS-220": CameraSpec("ERS-220", math.radians(57.6), math.radians(47.8), 176, 144, 25.0, 146.0, "ers2xx"),
}

# Tekkotsu's default.col: index, display RGB (what SegCam's colour table carries), by name.
COLORS: dict[str, tuple[int, tuple[int, int, int]]] = {
    "unclassified": (0, (128, 128, 128)),
    "unsaturated": (1, (167, 152, 116)),
    "green": (2, (108, 191, 73)),
    "yellow": (3, (188, 166, 13)),
    "orange": (4, (235, 127, 52)),
    "pink": (5, (235, 99, 163)),
    "blue": (6, (120, 158, 208)),
}


@dataclass(frozen=True)
class Marker:
    """A teammate's marker: a coloured band (vertical cylinder) around its body axis, in mm."""

    radius: float = 60.0
    bottom: float = 60.0  # above the ground
    top: float = 160.0

    @property
    def height(self) -> float:
        """The band's height."""
        return self.top - self.bottom


MARKER = Marker()


def rgb_to_yuv(r: float, g: float, b: float) -> tuple[int, int, int]:
    """Tekkotsu's RGB→YUV (Vision/colors.cc; the inverse of its viewer's YUV→RGB), clamped."""
    y = (8 * r + 16 * g + 3 * b) / 27
    u = 128 + (-4 * r - 8 * g + 12 * b) / 27
    v = 128 + (19 * r - 16 * g - 3 * b) / 27
    return tuple(max(0, min(255, round(c))) for c in (y, u, v))  # type: ignore[return-value]


def _p(a: float) -> Mat:  # pitch up about y
    c, s = math.cos(a), math.sin(a)
    return ((c, 0.0, -s), (0.0, 1.0, 0.0), (s, 0.0, c))


def _y(a: float) -> Mat:  # yaw left about z
    c, s = math.cos(a), math.sin(a)
    return ((c, -s, 0.0), (s, c, 0.0), (0.0, 0.0, 1.0))


def _x(a: float) -> Mat:  # roll about x
    c, s = math.cos(a), math.sin(a)
    return ((1.0, 0.0, 0.0), (0.0, c, -s), (0.0, s, c))


def _mm(a: Mat, b: Mat) -> Mat:
    return tuple(tuple(sum(a[i][k] * b[k][j] for k in range(3)) for j in range(3)) for i in range(3))  # type: ignore[return-value]


def _mv(a: Mat, v: Vec) -> Vec:
    return (
        a[0][0] * v[0] + a[0][1] * v[1] + a[0][2] * v[2],
        a[1][0] * v[0] + a[1][1] * v[1] + a[1][2] * v[2],
        a[2][0] * v[0] + a[2][1] * v[1] + a[2][2] * v[2],
    )


def _add(a: Vec, b: Vec) -> Vec:
    return (a[0] + b[0], a[1] + b[1], a[2] + b[2])


_C: Mat = ((0.0, 0.0, 1.0), (-1.0, 0.0, 0.0), (0.0, -1.0, 0.0))  # camera axes → body axes


@dataclass(frozen=True)
class Pose:
    """Where the camera is (body frame, mm) and how it is turned: ``M`` maps camera to body axes."""

    spec: CameraSpec
    M: Mat
    p: Vec

    def ray(self, xg: float, yg: float) -> Vec:
        """Camera-frame ray (r_z = 1) through generalized image coordinates ``(xg, yg)``."""
        s = self.spec
        y_range = s.height / s.width
        return (xg * math.tan(s.hfov / 2), yg * math.tan(s.vfov / 2) / y_range, 1.0)

    def pixel_ray(self, col: float, row: float, width: int) -> Vec:
        """Camera-frame ray through pixel-index position ``(col, row)`` of a layer ``width`` wide."""
        y_range = self.spec.height / self.spec.width
        return self.ray((2 * col + 1) / width - 1, (2 * row + 1) / width - y_range)

    def to_body(self, v: Vec) -> Vec:
        """A camera-frame direction in body axes."""
        return _mv(self.M, v)

    def project(self, q: Vec, width: int) -> tuple[float, float, float] | None:
        """Pixel-index ``(col, row)`` and depth of body-frame point ``q``; None behind the camera."""
        d = (q[0] - self.p[0], q[1] - self.p[1], q[2] - self.p[2])
        m = self.M
        cx = m[0][0] * d[0] + m[1][0] * d[1] + m[2][0] * d[2]  # M is a rotation: M^T d
        cy = m[0][1] * d[0] + m[1][1] * d[1] + m[2][1] * d[2]
        cz = m[0][2] * d[0] + m[1][2] * d[1] + m[2][2] * d[2]
        if cz <= 1.0:
            return None
        s = self.spec
        y_range = s.height / s.width
        xg = cx / cz / math.tan(s.hfov / 2)
        yg = cy / cz * y_range / math.tan(s.vfov / 2)
        return ((xg + 1) * width - 1) / 2, ((yg + y_range) * width - 1) / 2, cz


def camera_pose(spec: CameraSpec, tilt: float, pan: float, third: float) -> Pose:
    """The camera's pose in the body frame for head angles (rad; ``third`` is nod or roll)."""
    if spec.chain == "ers7":
        inner = _mm(_y(pan), _p(third))
        rot = _mm(_p(tilt), inner)
        p = _add((67.5, 0.0, 19.5), _mv(_p(tilt), _add((0.0, 0.0, 80.0), _mv(inner, (81.06, 0.0, -14.6)))))
    else:
        inner = _mm(_y(pan), _x(third))
        rot = _mm(_p(tilt), inner)
        p = _add((75.0, 0.0, 50.0), _mv(_p(tilt), _add((0.0, 0.0, 48.0), _mv(inner, (66.6, 0.0, 0.0)))))
    return Pose(spec, _mm(rot, _C), p)
