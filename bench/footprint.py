"""Benchmark 5: resident memory and idle CPU of one agent process, and of a 10-agent team.

Agents run as ``bite-agent`` processes (kinematic robots) through a ``bite router`` process; once
every agent runs, its idle behavior (no taskwork, a termination condition that never holds) leaves
it nothing to do but its heartbeats: the world's step and the state once a second, Zenoh's
keep-alives. Beside them, the floor: a bare Python process holding one zenoh client session with
bite's lease, doing nothing else.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from bite.bus import free_port

TICK = os.sysconf("SC_CLK_TCK")


def _spec(n: int) -> str:
    robots = ", ".join(f"{{id: r{i:02d}}}" for i in range(n))
    return (
        f"mission: idle{n}\nrobots: [{robots}]\nfacts: {{never: {{type: bool}}}}\nstart: wait\n"
        "behaviors:\n  wait: {team: true, until: never}\n"
    )


def _rss_mb(pid: int) -> float:
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    return 0.0


def _cpu_s(pid: int) -> float:
    """CPU seconds of every live thread of ``pid``, to the nanosecond (the scheduler's own count in
    ``/proc/<pid>/task/*/schedstat``): ``/proc/<pid>/stat`` counts in clock ticks of 10 ms, a
    tenth of a percent of a 10 s window, too coarse for an idle agent's few tenths."""
    total = 0
    for task in os.listdir(f"/proc/{pid}/task"):
        try:
            with open(f"/proc/{pid}/task/{task}/schedstat") as f:
                total += int(f.read().split()[0])
        except (FileNotFoundError, ProcessLookupError):
            pass  # a thread that ended meanwhile
    return total / 1e9


def _ticks_s(pid: int) -> float:
    """CPU seconds of ``pid`` in clock ticks (threads that ended included)."""
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / TICK


_BARE = """
import json, time, zenoh
c = zenoh.Config()
c.insert_json5("mode", '"client"')
c.insert_json5("connect/endpoints", json.dumps([{endpoint!r}]))
c.insert_json5("scouting/multicast/enabled", "false")
c.insert_json5("transport/link/tx/lease", "2000")
s = zenoh.open(c)
time.sleep(3600)
"""


def measure(n: int, settle: float, window: float, *, bare: bool = False) -> dict[str, Any]:
    with tempfile.TemporaryDirectory() as tmp:
        spec = Path(tmp) / "idle.yaml"
        spec.write_text(_spec(n))
        endpoint = f"tcp/127.0.0.1:{free_port()}"
        router = subprocess.Popen(
            [sys.executable, "-m", "bite_cli.main", "router", "--listen", endpoint], stdout=subprocess.PIPE
        )
        procs = []
        try:
            assert router.stdout is not None
            router.stdout.readline()
            for i in range(n):
                if bare:
                    procs.append(subprocess.Popen([sys.executable, "-c", _BARE.format(endpoint=endpoint)]))
                    continue
                procs.append(
                    subprocess.Popen(
                        [
                            sys.executable,
                            "-m",
                            "bite_cli.agent",
                            "--spec",
                            str(spec),
                            "--robot",
                            f"r{i:02d}",
                            "--connect",
                            endpoint,
                            "--log-level",
                            "error",
                        ],
                    )
                )
            time.sleep(settle)
            if any(p.poll() is not None for p in procs):
                raise RuntimeError("an idle agent exited early")
            cpu0 = [(_cpu_s(p.pid), _ticks_s(p.pid)) for p in procs]
            t0 = time.monotonic()
            time.sleep(window)
            wall = time.monotonic() - t0
            cpu = []
            for p, (ns0, ticks0) in zip(procs, cpu0, strict=True):
                spent = _cpu_s(p.pid) - ns0
                if spent < 0:  # a thread ended in the window and took its count along: ticks then
                    spent = _ticks_s(p.pid) - ticks0
                cpu.append(spent / wall * 100)
            rss = [_rss_mb(p.pid) for p in procs]
        finally:
            for p in [*procs, router]:
                p.send_signal(signal.SIGINT if p is router else signal.SIGTERM)
            for p in [*procs, router]:
                try:
                    p.wait(10)
                except subprocess.TimeoutExpired:
                    p.kill()
                    p.wait(10)
            if router.stdout is not None:
                router.stdout.close()
    return {
        "agents": n,
        "rss_mb_per_agent": round(sum(rss) / n, 1),
        "rss_mb_total": round(sum(rss), 1),
        "cpu_pct_per_agent": round(sum(cpu) / n, 2),
        "cpu_pct_total": round(sum(cpu), 2),
    }


def run(quick: bool) -> dict[str, Any]:
    settle, window = (3.0, 2.0) if quick else (6.0, 10.0)
    out = {"one": measure(1, settle, window), "bare": measure(1, settle, window, bare=True)}
    print("  footprint: one agent done", flush=True)
    if not quick:
        out["ten"] = measure(10, settle + 4, window)
        print("  footprint: ten agents done", flush=True)
    return out
