"""What the same Python costs when the CPU's caches no longer hold it: ``python -m bench.coldwork``.

An agent's decision is a path through a few hundred *distinct* Python functions, each run once,
started when a message wakes the loop after other processes ran on the core. This times two
pieces of pure Python of about 300 calls each on the loop thread (``time.thread_time_ns``):

- ``one loop``: one small function called 300 times (its code and data stay in the caches
  after the first call);
- ``300 functions``: 300 distinct functions, each called once, each touching its own object (a
  decision's shape: every call a new code object, new attribute lookups, new data);

each in three conditions, interleaved round by round so all are measured in the same seconds:
``warm`` (run right after the same work), ``after a sleep`` (``asyncio.sleep(SLEEP)`` first) and
``caches evicted`` (``EVICT_MB`` of memory walked first, as other processes would). The
distinct path after eviction, over the same path warm, is the multiplier that makes a decision's
few hundred calls cost a few hundred microseconds in ``bench.separate`` against some sixty in
``bench.kernelcost``'s back-to-back loop. Not part of ``python -m bench``.
"""

from __future__ import annotations

import argparse
import asyncio
import statistics
import time
from collections.abc import Callable

from .common import table

__all__ = ["run"]

CALLS = 300
SLEEP = 0.002  # seconds
EVICT_MB = 64


class _Thing:
    __slots__ = ("a", "b")

    def __init__(self, a: int) -> None:
        self.a = a
        self.b = a + 1


def _one(t: _Thing) -> int:
    return t.a + t.b


def one_loop() -> int:
    """One function, CALLS times."""
    things = _THINGS
    n = 0
    for i in range(CALLS):
        n += _one(things[i])
    return n


def _make_distinct() -> list[Callable[[_Thing], int]]:
    out: list[Callable[[_Thing], int]] = []
    for i in range(CALLS):  # distinct code objects, as a path through many functions has
        scope: dict[str, object] = {}
        exec(f"def f{i}(t):\n    x = t.a * {i + 1}\n    return x + t.b - {i}\n", scope)
        out.append(scope[f"f{i}"])  # type: ignore[arg-type]
    return out


_THINGS = [_Thing(i) for i in range(CALLS)]
_DISTINCT = _make_distinct()


def distinct() -> int:
    """CALLS distinct functions, once each, each on its own object."""
    n = 0
    for f, t in zip(_DISTINCT, _THINGS, strict=True):
        n += f(t)
    return n


def _evict(buf: bytearray) -> None:
    step = 64  # one byte per cache line
    for i in range(0, len(buf), step * 64):  # a strided walk in Python is too slow: slices touch lines
        buf[i : i + step * 64 : step] = bytes(64)


async def _measure(rounds: int) -> dict[tuple[str, str], list[int]]:
    works = {"one loop": one_loop, "300 functions": distinct}
    buf = bytearray(EVICT_MB << 20)
    out: dict[tuple[str, str], list[int]] = {}
    for k in range(rounds):
        for name, work in works.items():
            for cond in ("warm", "after a sleep", "caches evicted"):
                if cond == "warm":
                    work()
                elif cond == "after a sleep":
                    await asyncio.sleep(SLEEP)
                else:
                    _evict(buf)
                t = time.thread_time_ns()
                work()
                took = time.thread_time_ns() - t
                if k >= rounds // 10:  # the first tenth warms up
                    out.setdefault((name, cond), []).append(took)
    return out


def run(rounds: int = 200) -> list[list[object]]:
    """One row per work and condition: median and p90 µs, and the median over the same work warm."""
    got = asyncio.run(_measure(rounds))
    rows: list[list[object]] = []
    for (name, cond), xs in got.items():
        med = statistics.median(xs)
        warm = statistics.median(got[(name, "warm")])
        p90 = sorted(xs)[int(len(xs) * 0.9)]
        rows.append([name, cond, round(med / 1e3, 1), round(p90 / 1e3, 1), round(med / warm, 2)])
    return rows


def main() -> None:
    summary = __doc__.splitlines()[0] if __doc__ else None
    p = argparse.ArgumentParser(prog="python -m bench.coldwork", description=summary)
    p.add_argument("--rounds", type=int, default=200, help="of every work and condition, default 200")
    args = p.parse_args()
    head = ["work", "before it", "median us", "p90 us", "over warm"]
    print(table(f"about {CALLS} Python calls on the loop thread", head, run(args.rounds)))


if __name__ == "__main__":
    main()
