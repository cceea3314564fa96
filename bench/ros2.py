"""``python -m bench.ros2 [--quick]``: what bite's ROS 2 driver costs on top of rclpy itself.

1. Round trip. An *echo base* (its own process, a plain rclpy node in namespace ``/echo``) answers
   every ``geometry_msgs/Twist`` on ``cmd_vel`` at once with a ``nav_msgs/Odometry`` on ``odom``
   whose position x is the commanded velocity: the command's effect, back in the odometry. Two
   clients in this process time command -> effect: rclpy alone (publish, then ``spin_once`` on the
   same thread until the odometry shows the marker: rclpy's own round trip, read rclpy's default
   way and the way bite reads, raw on the events executor) and bite (``Ros2Driver.walk`` on the
   asyncio loop, then ``await next_reading()`` until the reading shows it: the driver's thread,
   its hand-off into the loop, the unit conversions). Blocks of each alternate, so the machine's
   drift hits all; the figures are bite's median minus each rclpy median.
2. CPU. Three simulated bases (``Ros2Sim``, 20 Hz odometry, in a process of their own) and, one
   after the other, two agent-side processes measured by their own CPU time over the same window:
   an idle asyncio loop, and the same loop driving base ``a`` through ``Ros2Driver`` (a reading
   per odometry, its teammates' odometry read too, a velocity command per reading: 20 Hz). The
   figure is the difference, in % of one core. Beside it, the floors no driver of this shape
   avoids, measured in the same run: the loop woken at 20 Hz by a thread (no ROS), and rclpy alone
   receiving the same three odometry topics; and the same pair with the robot's odometry alone
   (``peers: none``).

Every process keeps DDS discovery on this machine (``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``) in a
domain of the run's own; as root the run re-executes itself inside a private network namespace
(``unshare -n``, only ``lo`` up) unless ``--no-netns``. Nothing here asserts a time.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import random
import shutil
import statistics
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

from .common import machine, pct

ROOT = Path(__file__).resolve().parent.parent
ROLES = ("idle", "wake", "rclpy", "rclpy1", "alone", "drive")  # the CPU windows, one process each


def _env(domain: int) -> dict[str, str]:
    return {
        **os.environ,
        "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST",
        "ROS_DOMAIN_ID": str(domain),
        "PYTHONUNBUFFERED": "1",
    }


def _spawn(role: str, domain: int, *args: str) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-m", "bench.ros2", "--role", role, *args],
        env=_env(domain),
        cwd=ROOT,
        stdout=subprocess.PIPE,
        text=True,
    )


def _ready(proc: subprocess.Popen[str]) -> None:
    assert proc.stdout is not None
    line = proc.stdout.readline()
    if not line.startswith("ready"):
        raise RuntimeError(f"helper process did not start: {line!r}")


def _stop(proc: subprocess.Popen[str]) -> None:
    proc.terminate()
    try:
        proc.wait(10)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


# -- helper processes -------------------------------------------------------------------------------


def echo_base(seconds: float) -> None:
    """A base that answers each command at once with odometry whose x is the command's velocity."""
    from geometry_msgs.msg import Twist
    from nav_msgs.msg import Odometry
    from rclpy.qos import QoSProfile

    from bite.robots.ros2.link import _node
    from bite.robots.ros2.runtime import domain_of, open_context

    ctx = open_context(domain_of(None))
    node = _node("echo_base", "/echo", ctx)
    pub = node.create_publisher(Odometry, "odom", QoSProfile(depth=10))
    last = [0.0]

    def answer(v: float) -> None:
        msg = Odometry()
        msg.header.frame_id = "map"
        msg.pose.pose.position.x = v
        msg.pose.pose.orientation.w = 1.0
        pub.publish(msg)

    def on_cmd(m: Any) -> None:
        last[0] = m.linear.x
        answer(m.linear.x)

    node.create_subscription(Twist, "cmd_vel", on_cmd, QoSProfile(depth=10))
    node.create_timer(1.0, lambda: answer(last[0]))  # a first odometry for whoever connects
    from rclpy.executors import SingleThreadedExecutor

    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    print("ready", flush=True)
    end = time.monotonic() + seconds
    while time.monotonic() < end and ctx.ok():
        ex.spin_once(timeout_sec=0.2)
    node.destroy_node()
    ctx.try_shutdown()


def bases(seconds: float) -> None:
    """Three simulated bases (a, b, c) at 20 Hz odometry."""
    from bite.robots.ros2 import Ros2Sim
    from bite.robots.ros2.runtime import domain_of

    sim = Ros2Sim([("a", (0.0, 0.0, 0.0)), ("b", (0.0, 600.0, 0.0)), ("c", (0.0, -600.0, 0.0))], domain=domain_of(None))
    sim.start()
    print("ready", flush=True)
    try:
        time.sleep(seconds)
    finally:
        sim.close()


async def _window(seconds: float, body: Any) -> dict[str, float]:
    """CPU and wall time of this process over ``seconds`` while ``body(deadline)`` runs."""
    t0, c0 = time.monotonic(), time.process_time()
    extra = await body(t0 + seconds)
    return {"cpu_s": time.process_time() - c0, "wall_s": time.monotonic() - t0, **extra}


async def _agent(role: str, seconds: float) -> dict[str, float]:
    """One agent-side process: ``idle`` (the loop alone), ``wake`` (the loop woken at 20 Hz by a
    thread, no ROS: the floor of any driver that reads on a thread of its own), ``rclpy`` (the
    same three odometry topics read by rclpy alone, raw, on the events executor, no loop), or
    ``drive`` (Ros2Driver driving base a, its teammates' odometry read too); ``rclpy1`` and
    ``alone``: the same with the robot's own odometry only."""
    if role == "idle":

        async def idle(deadline: float) -> dict[str, float]:
            await asyncio.sleep(deadline - time.monotonic())
            return {}

        return await _window(seconds, idle)
    if role == "wake":
        loop = asyncio.get_running_loop()
        fresh = asyncio.Event()
        stop = threading.Event()

        def tick() -> None:
            while not stop.wait(0.05):
                loop.call_soon_threadsafe(fresh.set)

        thread = threading.Thread(target=tick, daemon=True)
        thread.start()

        async def woken(deadline: float) -> dict[str, float]:
            n = 0
            while time.monotonic() < deadline:
                fresh.clear()
                async with asyncio.timeout(2.0):
                    await fresh.wait()
                n += 1
            return {"readings": n}

        try:
            return await _window(seconds, woken)
        finally:
            stop.set()
    if role == "rclpy":
        return await asyncio.to_thread(_rclpy_alone, seconds, "abc")
    if role == "rclpy1":
        return await asyncio.to_thread(_rclpy_alone, seconds, "a")
    from bite.robots.ros2 import Ros2Driver, Ros2Options

    d = Ros2Driver("a", Ros2Options(peers="none" if role == "alone" else "odom"), teammates=("a", "b", "c"))
    await d.start()
    try:
        for _ in range(10):  # settle: discovery of the teammates' odometry
            await d.next_reading()

        async def driving(deadline: float) -> dict[str, float]:
            n = 0
            seen = 0
            while time.monotonic() < deadline:
                r = await d.next_reading()
                n += 1
                seen = max(seen, len(r.seen))
                d.walk(100.0, 0.0, 0.2 if r.heading < 1.0 else -0.2)
            return {"readings": n, "seen": seen}

        return await _window(seconds, driving)
    finally:
        d.stop()
        await d.close()


def _rclpy_alone(seconds: float, robots: str) -> dict[str, float]:
    from nav_msgs.msg import Odometry
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

    from bite.robots.ros2.link import _node, executor
    from bite.robots.ros2.runtime import domain_of, open_context

    ctx = open_context(domain_of(None))
    node = _node("bench_rclpy", "/", ctx)
    qos = QoSProfile(depth=5, history=HistoryPolicy.KEEP_LAST, reliability=ReliabilityPolicy.BEST_EFFORT)
    count = [0]
    for r in robots:
        node.create_subscription(Odometry, f"/{r}/odom", lambda _m: count.__setitem__(0, count[0] + 1), qos, raw=True)
    ex = executor(ctx)
    ex.add_node(node)
    end = time.monotonic() + 2.0
    while time.monotonic() < end:  # settle, as the driver does
        ex.spin_once(timeout_sec=0.1)
    t0, c0, n0 = time.monotonic(), time.process_time(), count[0]
    while time.monotonic() - t0 < seconds:
        ex.spin_once(timeout_sec=0.1)
    out = {"cpu_s": time.process_time() - c0, "wall_s": time.monotonic() - t0, "messages": float(count[0] - n0)}
    node.destroy_node()
    ctx.try_shutdown()
    return out


# -- the measurements ----------------------------------------------------------------------------------


class _RclpyClient:
    """A plain rclpy node commanding the echo base and spinning on the calling thread until the
    odometry shows the command: rclpy's own round trip. ``fast``: the way bite's driver reads
    (raw bytes, the events executor); else rclpy's default way (the single-threaded executor,
    each message a Python object)."""

    def __init__(self, fast: bool) -> None:
        from geometry_msgs.msg import Twist
        from nav_msgs.msg import Odometry
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

        from bite.robots.ros2 import cdr
        from bite.robots.ros2.link import _node, executor
        from bite.robots.ros2.runtime import domain_of, open_context

        self.ctx = open_context(domain_of(None))
        self.node = _node("bench_fast" if fast else "bench_rclpy", "/echo", self.ctx)
        self.pub = self.node.create_publisher(Twist, "cmd_vel", QoSProfile(depth=10))
        self.twist = Twist
        self.got: list[float] = []
        qos = QoSProfile(depth=5, history=HistoryPolicy.KEEP_LAST, reliability=ReliabilityPolicy.BEST_EFFORT)
        if fast:

            def raw(b: bytes) -> None:
                fields = cdr.odometry(b)
                if fields is not None:
                    self.got.append(fields[1])

            self.node.create_subscription(Odometry, "odom", raw, qos, raw=True)
            self.ex = executor(self.ctx)
        else:
            self.node.create_subscription(Odometry, "odom", lambda m: self.got.append(m.pose.pose.position.x), qos)
            self.ex = SingleThreadedExecutor(context=self.ctx)
        self.ex.add_node(self.node)

    def once(self, v: float) -> float:
        msg = self.twist()
        msg.linear.x = v / 1000.0
        self.got.clear()
        t0 = time.perf_counter()
        self.pub.publish(msg)
        deadline = t0 + 2.0
        while not any(abs(x * 1000.0 - v) < 1e-6 for x in self.got):
            if time.perf_counter() > deadline:
                return float("nan")
            self.ex.spin_once(timeout_sec=0.5)
        return time.perf_counter() - t0

    def close(self) -> None:
        self.ex.shutdown()
        self.node.destroy_node()
        self.ctx.try_shutdown()


async def round_trips(n: int) -> dict[str, Any]:
    """rclpy's own command -> odometry round trips (its default way and bite's way of reading)
    and bite's, in alternating blocks."""
    from bite.robots.ros2 import Ros2Driver, Ros2Options

    clients = {"rclpy": _RclpyClient(fast=False), "rclpy_fast": _RclpyClient(fast=True)}
    driver = Ros2Driver(
        "echo", Ros2Options(namespace="/echo", peers="none", resend=600.0, lost_after=10.0, forward=1000.0)
    )
    await driver.start()
    marker = 0

    def next_marker() -> float:
        nonlocal marker
        marker = marker % 900 + 1
        return float(marker)

    async def bite_once() -> float:
        v = next_marker()
        t0 = time.perf_counter()
        driver.walk(v, 0.0, 0.0)
        async with asyncio.timeout(2.0):
            while abs((await driver.next_reading()).x - v) > 1e-6:
                pass
        return time.perf_counter() - t0

    for _ in range(20):  # warm up every path (discovery, first allocations)
        for c in clients.values():
            c.once(next_marker())
        await bite_once()
    samples: dict[str, list[float]] = {name: [] for name in (*clients, "bite")}
    block = max(10, n // 10)
    while len(samples["bite"]) < n:
        for name, c in clients.items():
            samples[name] += [c.once(next_marker()) for _ in range(block)]
        for _ in range(block):
            samples["bite"].append(await bite_once())
    driver.stop()
    await driver.close()
    for c in clients.values():
        c.close()

    def ms(s: list[float]) -> dict[str, float]:
        s = [x for x in s if x == x]
        return {"p50_ms": round(pct(s, 50) * 1e3, 3), "p90_ms": round(pct(s, 90) * 1e3, 3), "n": len(s)}

    out: dict[str, Any] = {name: ms(s) for name, s in samples.items()}
    out["rclpy_lost"] = sum(1 for name in clients for x in samples[name] if x != x)
    ours = statistics.median(samples["bite"])
    for name in clients:
        kept = [x for x in samples[name] if x == x]
        out[f"bite_over_{name}_p50_ms"] = round((ours - statistics.median(kept)) * 1e3, 3)
    return out


def cpu(seconds: float, domain: int) -> dict[str, Any]:
    """An idle agent-side loop against one driving a base at 20 Hz, by their own CPU time."""
    sim = _spawn("bases", domain, "--seconds", str(len(ROLES) * (seconds + 30) + 60))
    try:
        _ready(sim)
        out: dict[str, Any] = {}
        for role in ROLES:
            p = _spawn(role, domain, "--seconds", str(seconds))
            assert p.stdout is not None
            out[role] = json.loads(p.stdout.read().strip().splitlines()[-1])
            p.wait(30)
    finally:
        _stop(sim)
    core = {role: 100 * out[role]["cpu_s"] / out[role]["wall_s"] for role in ROLES}
    out["readings_per_s"] = round(out["drive"]["readings"] / out["drive"]["wall_s"], 1)
    out["core_pct"] = {role: round(v, 3) for role, v in core.items()}
    out["beyond_idle_core_pct"] = round(core["drive"] - core["idle"], 3)
    # what no driver of this shape avoids: a loop woken at 20 Hz, and rclpy receiving the topics
    out["floors_beyond_idle_core_pct"] = round(core["wake"] + core["rclpy"] - 2 * core["idle"], 3)
    out["bite_own_core_pct"] = round(out["beyond_idle_core_pct"] - out["floors_beyond_idle_core_pct"], 3)
    # the same with the robot's own odometry only (peers none)
    out["alone_beyond_idle_core_pct"] = round(core["alone"] - core["idle"], 3)
    out["alone_floors_beyond_idle_core_pct"] = round(core["wake"] + core["rclpy1"] - 2 * core["idle"], 3)
    return out


def run(n: int, seconds: float) -> dict[str, Any]:
    domain = int(os.environ.get("ROS_DOMAIN_ID") or random.randint(1, 101))
    os.environ.update(_env(domain))
    echo = _spawn("echo", domain, "--seconds", "600")
    try:
        _ready(echo)
        trips = asyncio.run(round_trips(n))
    finally:
        _stop(echo)
    from importlib.metadata import version

    about = {**machine(), "ros-rclpy": version("ros-rclpy")}
    return {"round_trip": trips, "cpu": cpu(seconds, domain), "domain": domain, "machine": about}


def report(r: dict[str, Any]) -> str:
    t, c = r["round_trip"], r["cpu"]
    return "\n".join(
        [
            "ROS 2 driver (Fast DDS, one machine):",
            "  command -> odometry round trip, p50 / p90 ms:"
            f" rclpy's default way {t['rclpy']['p50_ms']} / {t['rclpy']['p90_ms']},"
            " rclpy read as bite reads (raw, events executor)"
            f" {t['rclpy_fast']['p50_ms']} / {t['rclpy_fast']['p90_ms']},"
            f" through bite {t['bite']['p50_ms']} / {t['bite']['p90_ms']} (n = {t['bite']['n']} each)",
            f"    bite minus rclpy at p50: {t['bite_over_rclpy_p50_ms']} ms (default way),"
            f" {t['bite_over_rclpy_fast_p50_ms']} ms (read as bite reads)",
            f"  CPU, % of one core: idle loop {c['core_pct']['idle']};"
            f" driving a base ({c['readings_per_s']} readings/s,"
            f" two teammates' odometry too) {c['core_pct']['drive']}: {c['beyond_idle_core_pct']} beyond idle",
            f"    floors in the same run: a loop woken at 20 Hz by a thread {c['core_pct']['wake']}, rclpy alone"
            f" reading the three topics {c['core_pct']['rclpy']}; bite's own share {c['bite_own_core_pct']}",
            f"  without teammates (peers none): {c['core_pct']['alone']},"
            f" {c['alone_beyond_idle_core_pct']} beyond idle; floors {c['alone_floors_beyond_idle_core_pct']}"
            f" (rclpy alone reading one topic {c['core_pct']['rclpy1']})",
        ]
    )


def _inside_netns() -> list[str] | None:
    """The command that re-runs this benchmark inside a private network namespace, if it can."""
    if os.geteuid() != 0 or not shutil.which("unshare") or not shutil.which("ip"):
        return None
    probe = subprocess.run(["unshare", "-n", "true"], capture_output=True, check=False)
    if probe.returncode != 0:
        return None
    inner = " ".join([sys.executable, "-m", "bench.ros2", "--no-netns", *sys.argv[1:]])
    return ["unshare", "-n", "sh", "-c", f"ip link set lo up && exec {inner}"]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    ap.add_argument("--role", choices=["echo", "bases", *ROLES])
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--n", type=int, default=500)
    ap.add_argument("--quick", action="store_true", help="small N, short windows (proves the benchmark runs)")
    ap.add_argument("--no-netns", action="store_true", help="run in this network namespace (localhost discovery)")
    ap.add_argument("--json", help="also write the results here")
    a = ap.parse_args()
    if a.role == "echo":
        echo_base(a.seconds)
        return
    if a.role == "bases":
        bases(a.seconds)
        return
    if a.role in ROLES:
        print(json.dumps(asyncio.run(_agent(a.role, a.seconds))), flush=True)
        return
    if not a.no_netns and (cmd := _inside_netns()) is not None:
        sys.exit(subprocess.run(cmd, cwd=ROOT, check=False).returncode)
    n, seconds = (20, 1.0) if a.quick else (a.n, a.seconds)
    results = run(n, seconds)
    print(report(results))
    if a.json:
        Path(a.json).write_text(json.dumps(results, indent=2) + "\n")


if __name__ == "__main__":
    main()
