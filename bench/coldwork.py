"""What the same Python costs right after the event loop slept: ``python -m bench.coldwork``.

An agent's decision runs when a message wakes its loop, after it slept (and, on a shared
machine, after other processes ran on the core). This times one fixed piece of pure Python
(``WORK``: about 300 small calls, objects made and a dict filled, the size of a decision's
kernel work) on the loop thread (``time.thread_time_ns``), alternating between running it
right after another turn of the loop and running it after ``asyncio.sleep(gap)``, so both are
measured in the same seconds. The ratio is the multiplier that makes a decision's few hundred
calls cost a few hundred microseconds in ``bench.separate``. Not part of ``python -m bench``.
"""

from __future__ import annotations

import argparse
import asyncio
import statistics
import time

from .common import table

__all__ = ["run"]


class _Thing:
    __slots__ = ("a", "b")

    def __init__(self, a: int) -> None:
        self.a = a
        self.b = a + 1


def _one(i: int) -> int:
    return _Thing(i).b


def work() -> int:
    """About 300 Python calls: 150 functions, 150 objects, a dict of 150."""
    d = {}
    for i in range(150):
        d[i] = _one(i)
    return len(d)


async def _measure(gaps: list[float], rounds: int) -> dict[float, list[int]]:
    out: dict[float, list[int]] = {g: [] for g in gaps}
    for k in range(rounds):
        for g in gaps:  # interleaved: every gap in every round
            await asyncio.sleep(g)
            t = time.thread_time_ns()
            work()
            if k >= rounds // 10:  # the first tenth warms up
                out[g].append(time.thread_time_ns() - t)
    return out


def run(rounds: int = 400, gaps_ms: tuple[float, ...] = (0.0, 0.5, 2.0, 10.0)) -> list[list[object]]:
    """One row per gap: the gap, median and p90 µs of the work, and the median over the no-gap one."""
    got = asyncio.run(_measure([g / 1e3 for g in gaps_ms], rounds))
    base = statistics.median(got[0.0]) if 0.0 in got else None
    rows: list[list[object]] = []
    for g, xs in got.items():
        med = statistics.median(xs)
        p90 = sorted(xs)[int(len(xs) * 0.9)]
        ratio = round(med / base, 2) if base else ""
        rows.append([f"{g * 1e3:g}", round(med / 1e3, 1), round(p90 / 1e3, 1), ratio])
    return rows


def main() -> None:
    summary = __doc__.splitlines()[0] if __doc__ else None
    p = argparse.ArgumentParser(prog="python -m bench.coldwork", description=summary)
    p.add_argument("--rounds", type=int, default=400, help="of every gap, default 400")
    args = p.parse_args()
    head = ["sleep before, ms", "median us", "p90 us", "over no sleep"]
    print(table("the same ~300 Python calls on the loop thread", head, run(args.rounds)))


if __name__ == "__main__":
    main()
