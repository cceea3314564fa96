"""Teammates in a camera frame: colour blobs, then bearing and distance from the camera's geometry.

The pipeline (docs/camera.md §4):

1. :func:`find_blobs`: per colour index, the largest 4-connected region (runs merged row to row,
   as CMVision does) together with any other at least a quarter its size (a marker split by the
   border or by a nearer teammate), at least ``min_area`` pixels, with its bounding box and which
   of its sides are cut: touching the image border, or a nearer teammate in front of it;
2. :func:`estimate`: the blob's centre column gives the horizontal direction from the camera
   (head pan, tilt and nod through :func:`~.camgeom.camera_pose`); along that direction the range
   to the marker's axis is solved so that the marker's predicted image extent (a band of known
   radius and height) matches the blob's: its width when neither side is cut, its height when
   neither top nor bottom is, both weighted by their pixel counts; failing both, its top edge.

Distances are from the body origin to the teammate's axis (mm), bearings relative to the body's
heading (rad, positive to the left), as :class:`~bite.robots.driver.Sighting` has them.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass

import numpy as np

from .camgeom import COLORS, MARKER, CameraSpec, Marker, Pose, camera_pose

__all__ = ["Blob", "Estimate", "estimate", "find_blobs", "match_colors", "segment_yuv"]


@dataclass(frozen=True)
class Blob:
    """A colour region: pixel count, inclusive bounding box, centroid, and which sides are cut."""

    index: int
    area: int
    x1: int
    y1: int
    x2: int
    y2: int
    cx: float
    cy: float
    cut: frozenset[str]  # of "left", "right", "top", "bottom": clipped by the border or occluded


@dataclass(frozen=True)
class Estimate:
    """Where a blob's teammate is: distance (mm), bearing (rad), and what the range came from."""

    distance: float
    bearing: float
    method: str  # "width", "height", "width+height" or "top"


def _runs(image: np.ndarray, index: int) -> list[tuple[int, int, int]]:
    """(row, first column, last column) of each run of ``index``."""
    mask = np.zeros((image.shape[0], image.shape[1] + 2), np.int8)
    mask[:, 1:-1] = image == index
    d = np.diff(mask, axis=1)
    rs, starts = np.nonzero(d == 1)
    _, ends = np.nonzero(d == -1)
    return list(zip(rs.tolist(), starts.tolist(), (ends - 1).tolist(), strict=True))


def _merged(runs: list[tuple[int, int, int]]) -> list[tuple[int, int, int]]:
    """The largest region with every other at least a quarter its size (one marker cut in two)."""
    parent = list(range(len(runs)))

    def root(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    by_row: dict[int, list[int]] = {}
    for i, (r, _, _) in enumerate(runs):
        by_row.setdefault(r, []).append(i)
    for i, (r, a, b) in enumerate(runs):
        for j in by_row.get(r - 1, ()):
            _, c, d = runs[j]
            if a <= d and c <= b:
                parent[root(i)] = root(j)
    groups: dict[int, list[tuple[int, int, int]]] = {}
    for i, run in enumerate(runs):
        groups.setdefault(root(i), []).append(run)
    sized = sorted(((sum(b - a + 1 for _, a, b in g), g) for g in groups.values()), key=lambda x: -x[0])
    return [run for size, g in sized if size * 4 >= sized[0][0] for run in g]


def find_blobs(image: np.ndarray, indices: Iterable[int], min_area: int = 8) -> dict[int, Blob]:
    """The region of each colour index in ``image`` (rows x columns), if big enough, with its cut sides.

    A side is cut where the region touches the border, or where a pixel just beyond the region's
    own edge belongs to a nearer teammate: one whose band's top is lower in the image (bands sit
    below the camera, so the nearer the lower), or to a colour nobody was looking for.
    """
    h, w = image.shape
    groups: dict[int, list[tuple[int, int, int]]] = {}
    for index in indices:
        runs = _runs(image, index)
        if runs:
            group = _merged(runs)
            if sum(b - a + 1 for _, a, b in group) >= min_area:
                groups[index] = group
    tops = {i: min(r for r, _, _ in g) for i, g in groups.items()}
    out: dict[int, Blob] = {}
    for index, group in groups.items():
        area = sum(b - a + 1 for _, a, b in group)
        x1, x2 = min(a for _, a, _ in group), max(b for _, _, b in group)
        y1, y2 = tops[index], max(r for r, _, _ in group)
        cx = sum((a + b) / 2 * (b - a + 1) for _, a, b in group) / area
        cy = sum(r * (b - a + 1) for r, a, b in group) / area
        occluders = np.ones(256, bool)  # a colour nobody looks for, or a nearer teammate's
        occluders[0] = occluders[index] = False
        for c, t in tops.items():
            occluders[c] = c != index and t > y1
        mask = np.zeros((y2 - y1 + 1, x2 - x1 + 1), bool)
        for r, a, b in group:
            mask[r - y1, a - x1 : b - x1 + 1] = True
        rows, cols = np.arange(y1, y2 + 1), np.arange(x1, x2 + 1)
        has_row, has_col = mask.any(axis=1), mask.any(axis=0)
        left = x1 + np.argmax(mask, axis=1)
        right = x2 - np.argmax(mask[:, ::-1], axis=1)
        top = y1 + np.argmax(mask, axis=0)
        bottom = y2 - np.argmax(mask[::-1, :], axis=0)
        # only where the region reaches its box: those rows and columns make its width and height
        at_l, at_r = has_row & (left <= x1 + 1), has_row & (right >= x2 - 1)
        at_t, at_b = has_col & (top <= y1 + 1), has_col & (bottom >= y2 - 1)
        beyond = {
            "left": (x1 == 0, image[rows[at_l], np.maximum(left[at_l] - 1, 0)]),
            "right": (x2 == w - 1, image[rows[at_r], np.minimum(right[at_r] + 1, w - 1)]),
            "top": (y1 == 0, image[np.maximum(top[at_t] - 1, 0), cols[at_t]]),
            "bottom": (y2 == h - 1, image[np.minimum(bottom[at_b] + 1, h - 1), cols[at_b]]),
        }
        cut = {side for side, (border, px) in beyond.items() if border or bool(occluders[px].any())}
        out[index] = Blob(index, area, x1, y1, x2, y2, cx, cy, frozenset(cut))
    return out


def match_colors(table: Sequence[tuple[int, int, int]], names: Iterable[str]) -> dict[str, int]:
    """The index of each named default.col colour in a frame's colour table (matched by RGB)."""
    out = {}
    for name in names:
        if name not in COLORS:
            continue
        want = COLORS[name][1]
        best = min(range(len(table)), key=lambda i: sum((a - b) ** 2 for a, b in zip(table[i], want, strict=True)))
        if table and sum((a - b) ** 2 for a, b in zip(table[best], want, strict=True)) <= 30**2 and best != 0:
            out[name] = best
    return out


def segment_yuv(yuv: np.ndarray, table: Sequence[tuple[int, int, int]], chroma: float = 24.0) -> np.ndarray:
    """Classify Y/U/V pixels to the nearest table colour by chroma (0 when none is within ``chroma``)."""
    from .camgeom import rgb_to_yuv

    ref = np.array([rgb_to_yuv(*c) for c in table], np.float32)
    uv = yuv[..., 1:].astype(np.float32)
    dist = np.linalg.norm(uv[..., None, :] - ref[None, None, :, 1:], axis=-1)
    best = np.argmin(dist, axis=-1)
    ok = np.take_along_axis(dist, best[..., None], axis=-1)[..., 0] <= chroma
    return np.where(ok & (best > 1), best, 0).astype(np.uint8)


def _extent(
    pose: Pose, cx: float, cy: float, s: float, u: tuple[float, float], marker: Marker, w: int
) -> tuple[float, ...]:
    """Predicted left, right, top, bottom (pixel-index units) of a band whose axis is ``s`` along ``u``."""
    r = marker.radius
    ax, ay = cx + s * u[0], cy + s * u[1]
    phi = math.acos(min(1.0, r / s))
    bx, by = -u[0], -u[1]  # from the axis back to the camera
    tangents = []
    for sign in (1.0, -1.0):
        c, sn = math.cos(sign * phi), math.sin(sign * phi)
        tangents.append((ax + r * (c * bx - sn * by), ay + r * (sn * bx + c * by)))
    front = (ax + r * bx, ay + r * by)
    floor = pose.spec.floor
    zt, zb, zm = marker.top - floor, marker.bottom - floor, (marker.top + marker.bottom) / 2 - floor
    cols: list[float] = []
    tops: list[float] = []
    bottoms: list[float] = []
    for x, y in tangents:
        for z, sink in ((zm, None), (zt, tops), (zb, bottoms)):
            q = pose.project((x, y, z), w)
            if q is None:
                return ()
            cols.append(q[0])  # a rolled image (pan with tilt or nod) widens the band's box
            if sink is not None:
                sink.append(q[1])
    for z, sink in ((zt, tops), (zb, bottoms)):
        q = pose.project((front[0], front[1], z), w)
        if q is None:
            return ()
        sink.append(q[1])
    return (min(cols), max(cols), min(tops), max(bottoms))


def _solve(f: Callable[[float], float | None], lo: float, hi: float) -> float:
    """The range in [lo, hi] where the decreasing ``f`` crosses zero (Illinois regula falsi in log space).

    ``f`` is None where the band would be behind the camera: the root is farther.
    """
    a, b = math.log(lo), math.log(hi)
    fa, fb = f(lo), f(hi)
    if fb is None or fb > 0:
        return hi
    side = 0
    for _ in range(40):
        if fa is None or fa - fb <= 0:
            m = (a + b) / 2
        else:
            m = b - fb * (b - a) / (fb - fa)
            m = min(max(m, a + 1e-9), b - 1e-9)
        fm = f(math.exp(m))
        if fm is None or fm > 0:
            a, fa = m, fm
            if side == -1 and fb is not None:
                fb /= 2
            side = -1
        else:
            b, fb = m, fm
            if side == 1 and fa is not None:
                fa /= 2
            side = 1
        if b - a < 1e-5 or (fm is not None and abs(fm) < 1e-4):
            return math.exp(m)
    return math.exp((a + b) / 2)


def estimate(
    blob: Blob, spec: CameraSpec, head: tuple[float, float, float], w: int, marker: Marker = MARKER
) -> Estimate | None:
    """Distance and bearing of the teammate whose marker makes ``blob`` in a ``w``-wide layer."""
    pose = camera_pose(spec, *head)
    d = pose.to_body(pose.pixel_ray((blob.x1 + blob.x2) / 2, (blob.y1 + blob.y2) / 2, w))
    norm = math.hypot(d[0], d[1])
    if norm < 1e-6:
        return None
    u = (d[0] / norm, d[1] / norm)
    px, py = pose.p[0], pose.p[1]
    lo, hi = marker.radius + 20.0, 20000.0
    width_px, height_px = blob.x2 - blob.x1 + 1, blob.y2 - blob.y1 + 1
    sides = {"left", "right"} & blob.cut
    ends = {"top", "bottom"} & blob.cut
    if sides and ends and "top" in blob.cut:
        return None
    method = "+".join(n for n, cut in (("width", sides), ("height", ends)) if not cut) or "top"

    def solve(u: tuple[float, float]) -> float:
        def ext(s: float) -> tuple[float, ...]:
            return _extent(pose, px, py, s, u, marker, w)

        parts: list[tuple[float, float]] = []
        if not sides:
            parts.append((_solve(lambda s: (e[1] - e[0] - width_px) if (e := ext(s)) else None, lo, hi), width_px))
        if not ends:
            parts.append((_solve(lambda s: (e[3] - e[2] - height_px) if (e := ext(s)) else None, lo, hi), height_px))
        if parts:
            return sum(s * wt for s, wt in parts) / sum(wt for _, wt in parts)
        # the top edge rises in the image as the band goes farther (the camera is above it)
        return _solve(lambda s: (e[2] - (blob.y1 - 0.5)) if (e := ext(s)) else None, lo, hi)

    s = solve(u)
    if method != "top" and "top" not in blob.cut:
        # the band's top edge must fall where the range says: a sliver of the band (its middle below
        # the image, say) has a misleading width or height, but its top edge is still right
        e = _extent(pose, px, py, s, u, marker, w)
        if not e or abs(e[2] - (blob.y1 - 0.5)) > 3.0:
            method = "top"
            s = _solve(
                lambda s: (e[2] - (blob.y1 - 0.5)) if (e := _extent(pose, px, py, s, u, marker, w)) else None, lo, hi
            )
    e = _extent(pose, px, py, s, u, marker, w)
    if not e or width_px < (0.4 if sides else 0.6) * (e[1] - e[0]):
        # a sliver (at the border, beside a nearer teammate, or one end of a band whose middle is
        # below the image): its direction is unknown
        return None
    if len(sides) == 1:
        # one side cut by the border or a nearer teammate: aim so that the other edge falls where it is seen
        fx = (w / 2) / math.tan(spec.hfov / 2)
        for _ in range(4):
            e = _extent(pose, px, py, s, u, marker, w)
            if not e:
                break
            delta = e[1] - (blob.x2 + 0.5) if "left" in sides else e[0] - (blob.x1 - 0.5)
            a = delta / fx  # predicted edge too far right: the teammate is more to the left
            u = (u[0] * math.cos(a) - u[1] * math.sin(a), u[0] * math.sin(a) + u[1] * math.cos(a))
            s = solve(u)
    x, y = px + s * u[0], py + s * u[1]
    return Estimate(math.hypot(x, y), math.atan2(y, x), method)
