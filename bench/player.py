"""``python -m bench.player [--runs N]``: the Player driver against a local Player+Stage server.

Measures, in one run against one server (a one-robot Stage world this starts):

* start: ``PlayerDriver.start()`` (connect, banner, PULL mode, device list, four subscriptions,
  geometry, motor power, first reading), beside the floor of a bare TCP connect and banner read;
* cycles: how many Player cycles (PULL rounds, one per 100 ms Stage step) pass from a velocity
  command to the first odometry that moved. The command goes out just after a reading; cycle 1 is
  the next round.

Nothing is asserted; it needs a Player binary (``find_player``).
"""

from __future__ import annotations

import argparse
import asyncio
import statistics
import tempfile
import time
from pathlib import Path

from bite.logs import configure_logging
from bite.robots.player import PlayerClient, PlayerDriver, StageFleet, find_player


async def _measure(runs: int, speed: float) -> dict[str, object]:
    with tempfile.TemporaryDirectory() as tmp:
        fleet = StageFleet(["r"], {"r": (0.0, 0.0, 0.0)}, {}, workdir=Path(tmp), speed=speed)
        async with fleet:
            opts = fleet.options("r")
            floor, start = [], []
            for _ in range(runs):
                t0 = time.perf_counter()
                async with PlayerClient(opts.host, opts.port):
                    floor.append(time.perf_counter() - t0)
                t0 = time.perf_counter()
                d = PlayerDriver("r", opts)
                await d.start()
                start.append(time.perf_counter() - t0)
                await d.close()
            cycles = []
            async with PlayerDriver("r", opts) as d:
                for k in range(runs):
                    forward = 200.0 if k % 2 == 0 else -200.0
                    before = await d.next_reading()
                    d.walk(forward, 0.0, 0.0)
                    for n in range(1, 21):
                        r = await d.next_reading()
                        if abs(r.x - before.x) > 0.5:
                            cycles.append(n)
                            break
                    d.stop()
                    for _ in range(3):  # let it come to rest before the next trial
                        await d.next_reading()
    return {
        "runs": runs,
        "speed": speed,
        "floor_connect_banner_ms_p50": round(1000 * statistics.median(floor), 2),
        "driver_start_ms_p50": round(1000 * statistics.median(start), 2),
        "driver_start_ms_max": round(1000 * max(start), 2),
        "start_over_floor_p50": round(statistics.median(start) / statistics.median(floor), 1),
        "cycles_to_odometry": {str(c): cycles.count(c) for c in sorted(set(cycles))},
        "cycles_to_odometry_max": max(cycles) if cycles else None,
    }


def main() -> None:
    p = argparse.ArgumentParser(prog="python -m bench.player", description=__doc__.splitlines()[0])
    p.add_argument("--runs", type=int, default=20)
    p.add_argument("--speed", type=float, default=1.0)
    args = p.parse_args()
    configure_logging("warning")
    if find_player() is None:
        raise SystemExit("no Player server found (PLAYER_STAGE_PREFIX, PATH or /opt/player-stage)")
    res = asyncio.run(_measure(args.runs, args.speed))
    for k, v in res.items():
        print(f"{k:32} {v}")


if __name__ == "__main__":
    main()
