"""``python -m bench.camera [--runs N] [--speed S] [--samples N]``: what camera perception costs.

Two measurements, nothing asserted:

1. *The estimate's error*: teammates placed at random (range 300-3000 mm, anywhere in view) and
   rendered, SegCam-encoded, decoded and estimated exactly as the adapter does, for a level head
   (the formation's) and for a pitched head (tilt and nod); error against the true bearing and
   distance, by range band.
2. *The formation*: ``examples/formation/formation.yaml`` (configuration 1) run in one process with
   simulated AIBOs, camera perception against the simulator's ground-truth feed: task time, the
   followers' own view of their slot error, and the true slot error sampled from the world at
   every step.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import random
import statistics
import sys
from pathlib import Path
from typing import Any, ClassVar

from bite import team as team_mod
from bite.logs import configure_logging
from bite.robots import KinematicWorld
from bite.robots.aibo import FleetConfig, SimFleet, adapter
from bite.robots.aibo.camclient import CameraPerception
from bite.robots.aibo.camframe import Frame, decode_frame, encode_segcam
from bite.robots.aibo.camgeom import CAMERAS
from bite.robots.aibo.camrender import Target, palette, render
from bite.robots.aibo.vision import estimate, find_blobs
from bite.spec import load_team

from .common import table

FORMATION = Path(__file__).resolve().parent.parent / "examples" / "formation" / "formation.yaml"
BANDS = ((300, 450), (450, 700), (700, 1500), (1500, 3000))


def perception_error(samples: int, seed: int = 1) -> dict[str, Any]:
    """Bearing and distance error of rendered, encoded, decoded and estimated teammates, by band."""
    spec = CAMERAS["ERS-7"]
    w, h = spec.layer_size(1)
    rng = random.Random(seed)
    rows: dict[str, list[tuple[float, float, float] | None]] = {}
    for k in range(samples):
        level = k % 2 == 0
        d = rng.uniform(300, 3000)
        pan = rng.uniform(-1.5, 1.5)
        b = pan + rng.uniform(-0.45, 0.45)  # within the field of view (half of 56.9 degrees)
        head = (0.0, pan, 0.0) if level else (rng.uniform(-0.3, 0.0), pan, rng.uniform(-0.2, 0.3))
        img = render(spec, head, [Target(d * math.cos(b), d * math.sin(b), 5)], w, h)
        frame, _ = decode_frame(encode_segcam(img, palette(), layer=4, ts=0, frame=k))
        assert frame.indices is not None
        blob = find_blobs(frame.indices, [5]).get(5)
        est = estimate(blob, spec, head, w) if blob is not None else None
        band = next(f"{lo}-{hi}" for lo, hi in BANDS if lo <= d < hi or hi == 3000)
        key = f"{'level' if level else 'pitched'} {band}"
        if img.any():  # something of it is in the image at all
            rows.setdefault(key, []).append(
                None if est is None else (d, (est.distance - d) / d * 100, math.degrees(est.bearing - b))
            )
    out = {}
    for key, vals in sorted(rows.items()):
        got = [v for v in vals if v is not None]
        de, be = [v[1] for v in got], [v[2] for v in got]
        out[key] = {
            "n": len(vals),
            "detected": len(got),
            "distance_bias_pct": round(statistics.fmean(de), 2) if de else None,
            "distance_rms_pct": round(math.sqrt(statistics.fmean(x * x for x in de)), 2) if de else None,
            "distance_p95_abs_pct": round(sorted(abs(x) for x in de)[int(0.95 * (len(de) - 1))], 2) if de else None,
            "bearing_rms_deg": round(math.sqrt(statistics.fmean(x * x for x in be)), 3) if be else None,
            "bearing_p95_abs_deg": round(sorted(abs(x) for x in be)[int(0.95 * (len(be) - 1))], 3) if be else None,
            "bearing_max_abs_deg": round(max(abs(x) for x in be), 3) if be else None,
        }
    return out


class _Live(CameraPerception):
    """The adapter's camera client, checking each frame's sightings against the world's poses."""

    world: ClassVar[KinematicWorld | None] = None
    errors: ClassVar[list[tuple[float, float, float]]] = []  # true range, distance error %, bearing error deg

    def _perceive(self, frame: Frame) -> None:
        super()._perceive(frame)
        world = _Live.world
        if world is None or self.robot not in world.bodies:
            return
        me = world.bodies[self.robot]
        for s in self.seen:
            it = world.bodies[s.robot]
            dx, dy = it.x - me.x, it.y - me.y
            d = math.hypot(dx, dy)
            b = math.atan2(dy, dx) - me.heading
            db = math.degrees(math.atan2(math.sin(s.bearing - b), math.cos(s.bearing - b)))
            _Live.errors.append((d, (s.distance - d) / d * 100, db))


class _Sampler:
    """True slot error of each follower, from the world's poses at every step (set as SimFleet)."""

    slots: ClassVar[dict[str, tuple[str, float, float]]] = {}  # follow behavior -> (target, behind, left)
    stacks: ClassVar[dict[str, list[str]]] = {}
    errors: ClassVar[list[float]] = []

    @classmethod
    def fleet(cls, *args: Any, **kw: Any) -> SimFleet:
        fleet = SimFleet(*args, **kw)
        _Live.world = fleet.world
        fleet.world.on_step(lambda t: cls.sample(fleet))
        return fleet

    @classmethod
    def sample(cls, fleet: SimFleet) -> None:
        running = {s[-1]: r for r, s in cls.stacks.items() if s}
        bodies = fleet.world.bodies
        for robot, stack in cls.stacks.items():
            slot = cls.slots.get(stack[-1]) if stack else None
            target = running.get(slot[0]) if slot else None
            if slot is None or target is None or robot not in bodies or target not in bodies:
                continue
            me, it = bodies[robot], bodies[target]
            c, s = math.cos(me.heading), math.sin(me.heading)
            dx, dy = it.x - me.x, it.y - me.y
            rel = (c * dx + s * dy, -s * dx + c * dy)
            cls.errors.append(math.hypot(rel[0] - slot[1], rel[1] + slot[2]))


async def formation(perception: str, speed: float) -> dict[str, Any]:
    """One run of the formation with ``perception`` (camera or truth)."""
    team = load_team(str(FORMATION), "1")
    _Sampler.slots = {
        name: (str(b.params["target"]), float(b.params.get("behind", 500)), float(b.params.get("left", 0)))
        for name, b in team.spec.behaviors.items()
        if "target" in b.params
    }
    _Sampler.stacks, _Sampler.errors = {}, []
    _Live.errors = []

    def on_state(state: Any) -> None:
        _Sampler.stacks[state.sender] = list(state.stack)

    team_mod.SimFleet = _Sampler.fleet  # type: ignore[assignment,misc]
    adapter.CameraPerception = _Live  # type: ignore[misc]
    try:
        report = await team_mod.run_team(team, speed=speed, on_state=on_state, fleet=FleetConfig(perception=perception))
    finally:
        team_mod.SimFleet = SimFleet  # type: ignore[misc]
        adapter.CameraPerception = CameraPerception  # type: ignore[misc]
    errs = sorted(_Sampler.errors)
    return {
        "ok": report.ok,
        "task_s": round(report.robot_task_s, 2),
        "seen_error_mean_mm": round(report.extra("formation_error.mean") or float("nan"), 1),
        "true_error_mean_mm": round(statistics.fmean(errs), 1) if errs else None,
        "true_error_p95_mm": round(errs[int(0.95 * (len(errs) - 1))], 1) if errs else None,
        "collisions": report.world.collisions if report.world else None,
        "live": list(_Live.errors),
    }


async def main_async(runs: int, speed: float, samples: int) -> dict[str, Any]:
    results: dict[str, Any] = {"perception_error": perception_error(samples), "formation": {}}
    for perception in ("camera", "truth"):
        results["formation"][perception] = [await formation(perception, speed) for _ in range(runs)]
    results["live"] = live_table(results["formation"]["camera"])
    for r in results["formation"]["truth"]:
        r.pop("live", None)
    return results


def live_table(runs: list[dict[str, Any]]) -> dict[str, Any]:
    """The sightings of camera runs against the world's poses at the frame, by range band."""
    rows = [e for r in runs for e in r.pop("live", [])]
    out = {}
    for lo, hi in ((0, 450), (450, 700), (700, 1500), (1500, 10000)):
        sel = [e for e in rows if lo <= e[0] < hi]
        if sel:
            de, be = [e[1] for e in sel], [e[2] for e in sel]
            out[f"{lo}-{hi}"] = {
                "n": len(sel),
                "distance_bias_pct": round(statistics.fmean(de), 2),
                "distance_rms_pct": round(math.sqrt(statistics.fmean(x * x for x in de)), 2),
                "bearing_bias_deg": round(statistics.fmean(be), 3),
                "bearing_rms_deg": round(math.sqrt(statistics.fmean(x * x for x in be)), 3),
            }
    return out


def report(results: dict[str, Any]) -> str:
    err = results["perception_error"]
    cols = ("n", "detected", "distance_bias_pct", "distance_rms_pct", "distance_p95_abs_pct")
    cols += ("bearing_rms_deg", "bearing_p95_abs_deg", "bearing_max_abs_deg")
    out = [
        table(
            "Camera estimate against ground truth (ERS-7 SegCam 208x160; distance error in %, bearing in degrees)",
            ["head, range mm", "n", "detected", "dist bias", "dist rms", "dist p95", "brg rms", "brg p95", "brg max"],
            [[k, *(v[c] for c in cols)] for k, v in err.items()],
        )
    ]
    rows = []
    for perception, runs in results["formation"].items():
        for i, r in enumerate(runs):
            rows.append([perception, i + 1, r["ok"], r["task_s"], r["seen_error_mean_mm"], r["true_error_mean_mm"],
                         r["true_error_p95_mm"], r["collisions"]])  # fmt: skip
    out.append(
        table(
            "Formation (configuration 1): camera perception against the ground-truth feed",
            ["perception", "run", "ok", "task s (robot)", "seen err", "true err mean", "true err p95", "collisions"],
            rows,
        )
    )
    live = results["live"]
    out.append(
        table(
            "Camera sightings during the formation runs against the world at the frame (%, degrees)",
            ["range mm", "n", "dist bias", "dist rms", "bearing bias", "bearing rms"],
            [
                [k, v["n"], v["distance_bias_pct"], v["distance_rms_pct"], v["bearing_bias_deg"], v["bearing_rms_deg"]]
                for k, v in live.items()
            ],
        )
    )
    return "\n".join(out)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--runs", type=int, default=3, help="formation runs per perception")
    parser.add_argument("--speed", type=float, default=2.0, help="simulated time runs this many times faster")
    parser.add_argument("--samples", type=int, default=2000, help="placements for the estimate's error")
    parser.add_argument("--json", help="also write the results here")
    args = parser.parse_args()
    configure_logging("error")
    results = asyncio.run(main_async(args.runs, args.speed, args.samples))
    print(report(results))
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=2))
    sys.exit(0)


if __name__ == "__main__":
    main()
