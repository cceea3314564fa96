"""Simulated differential-drive bases as real rclpy nodes (``bite ros2-sim``, ``bite run --driver ros2``).

Each base is a node in the namespace of its robot (``/a``): it obeys ``geometry_msgs/Twist`` on
``cmd_vel`` (reliable) within the velocity limits of a small base (a TurtleBot3 Burger's: 0.22 m/s,
2.84 rad/s; it cannot strafe), stops when no command came for half a second (as
``diff_drive_controller`` does), and publishes ``nav_msgs/Odometry`` on ``odom`` at ``rate`` Hz in
the shared frame (``map``), as a localised fleet or a multi-robot simulator gives it. With ``scan``,
each also publishes a ``sensor_msgs/LaserScan`` on ``scan`` (360 beams, 5 Hz, sensor-data QoS) in
which the other bases are discs.

Every base of one :class:`Ros2Sim` shares one context and one executor thread; ``speed`` makes
the bases move that many times faster than the wall clock (the run's ``--speed``). The bases'
true poses are :meth:`Ros2Sim.poses`, the ground truth a fleet mirrors into a world.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from .geometry import M, wrap, yaw_quaternion
from .link import _node, executor
from .runtime import load, open_context

__all__ = ["BURGER", "BaseLimits", "Ros2Sim"]


@dataclass(frozen=True)
class BaseLimits:
    """A differential-drive base's limits (mm/s, rad/s, s, mm)."""

    forward: float = 220.0
    turn: float = 2.84
    cmd_timeout: float = 0.5  # wall seconds without a command: the base stops
    radius: float = 105.0  # its footprint, for the other bases' scans
    scan_range: float = 3500.0


BURGER = BaseLimits()


def _clamp(v: float, lim: float) -> float:
    return 0.0 if not math.isfinite(v) else max(-lim, min(lim, v))


class _Base:
    def __init__(self, sim: Ros2Sim, robot: str, pose: tuple[float, float, float]) -> None:
        from geometry_msgs.msg import Twist
        from nav_msgs.msg import Odometry
        from rclpy.qos import QoSProfile, qos_profile_sensor_data
        from sensor_msgs.msg import LaserScan

        self.sim = sim
        self.robot = robot
        self.x, self.y, self.heading = pose
        self.cmd = (0.0, 0.0)
        self.cmd_at = -math.inf
        self.commands = 0
        self.last = time.monotonic()
        self.node = _node("sim_base", f"/{robot}", sim.ctx)
        self._odom_msg = Odometry
        self._scan_msg = LaserScan
        self.odom = self.node.create_publisher(Odometry, "odom", QoSProfile(depth=10))
        self.node.create_subscription(Twist, "cmd_vel", self._on_cmd, QoSProfile(depth=10))
        self.node.create_timer(1.0 / sim.rate, self._step)
        if sim.scan:
            self.scan = self.node.create_publisher(LaserScan, "scan", qos_profile_sensor_data)
            self.node.create_timer(0.2, self._publish_scan)

    def _on_cmd(self, msg: Any) -> None:
        lim = self.sim.limits
        self.cmd = (_clamp(msg.linear.x * M, lim.forward), _clamp(msg.angular.z, lim.turn))
        self.cmd_at = time.monotonic()
        self.commands += 1

    def _step(self) -> None:
        now = time.monotonic()
        dt, self.last = (now - self.last) * self.sim.speed, now
        if now - self.cmd_at > self.sim.limits.cmd_timeout:
            self.cmd = (0.0, 0.0)
        v, w = self.cmd
        with self.sim.lock:
            if abs(w) < 1e-9:
                self.x += v * dt * math.cos(self.heading)
                self.y += v * dt * math.sin(self.heading)
            else:  # the exact arc of a unicycle at constant (v, w)
                h2 = self.heading + w * dt
                self.x += v / w * (math.sin(h2) - math.sin(self.heading))
                self.y -= v / w * (math.cos(h2) - math.cos(self.heading))
            self.heading = wrap(self.heading + w * dt)
        msg = self._odom_msg()
        msg.header.stamp = self.node.get_clock().now().to_msg()
        msg.header.frame_id = self.sim.frame
        msg.child_frame_id = f"{self.robot}/base_link"
        msg.pose.pose.position.x = self.x / M
        msg.pose.pose.position.y = self.y / M
        qx, qy, qz, qw = yaw_quaternion(self.heading)
        o = msg.pose.pose.orientation
        o.x, o.y, o.z, o.w = qx, qy, qz, qw
        msg.twist.twist.linear.x = v * self.sim.speed / M
        msg.twist.twist.angular.z = w * self.sim.speed
        self.odom.publish(msg)

    def _publish_scan(self) -> None:
        lim = self.sim.limits
        beams = 360
        inc = 2 * math.pi / beams
        ranges = [math.inf] * beams
        for other in self.sim.bases.values():
            if other is self:
                continue
            dx, dy = other.x - self.x, other.y - self.y
            dist = math.hypot(dx, dy)
            if dist <= lim.radius or dist - lim.radius > lim.scan_range:
                continue
            half = math.asin(lim.radius / dist)
            centre = wrap(math.atan2(dy, dx) - self.heading)
            first, last = math.floor((centre - half + math.pi) / inc), math.ceil((centre + half + math.pi) / inc)
            for i in range(first, last):
                a = -math.pi + i * inc
                off = wrap(a - centre)
                if abs(off) <= half:  # the near side of the disc, along beam a
                    r = dist * math.cos(off) - math.sqrt(max(0.0, lim.radius**2 - (dist * math.sin(off)) ** 2))
                    ranges[i % beams] = min(ranges[i % beams], r / M)
        msg = self._scan_msg()
        msg.header.stamp = self.node.get_clock().now().to_msg()
        msg.header.frame_id = f"{self.robot}/base_scan"
        msg.angle_min, msg.angle_max, msg.angle_increment = -math.pi, math.pi - inc, inc
        msg.range_min, msg.range_max = 0.12, lim.scan_range / M
        msg.ranges = [r if math.isfinite(r) else math.inf for r in ranges]
        self.scan.publish(msg)


class Ros2Sim:
    """Simulated bases (robot id and start pose: mm, mm, rad) in ``domain`` (blocking methods:
    call them in a worker thread, never on an event loop)."""

    def __init__(
        self,
        robots: Sequence[tuple[str, tuple[float, float, float]]],
        *,
        domain: int,
        speed: float = 1.0,
        rate: float = 20.0,
        frame: str = "map",
        scan: bool = False,
        limits: BaseLimits = BURGER,
    ) -> None:
        self.robots = list(robots)
        self.domain = domain
        self.speed = speed
        self.rate = rate
        self.frame = frame
        self.scan = scan
        self.limits = limits
        self.lock = threading.Lock()
        self.bases: dict[str, _Base] = {}
        self.ctx: Any = None
        self._executor: Any = None
        self._thread: threading.Thread | None = None
        self._stopping = threading.Event()

    def start(self) -> None:
        """Create every base's node and start spinning them."""
        load()
        self.ctx = open_context(self.domain)
        self._executor = executor(self.ctx)
        for robot, pose in self.robots:
            base = self.bases[robot] = _Base(self, robot, pose)
            self._executor.add_node(base.node)
        self._thread = threading.Thread(target=self._spin, name="rclpy-sim", daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        from rclpy.executors import ExternalShutdownException

        try:
            while not self._stopping.is_set() and self.ctx.ok():
                self._executor.spin_once(timeout_sec=0.5)
        except ExternalShutdownException:
            pass

    def poses(self) -> dict[str, tuple[float, float, float]]:
        """Every base's true pose now (mm, mm, rad)."""
        with self.lock:
            return {r: (b.x, b.y, b.heading) for r, b in self.bases.items()}

    def commands(self) -> dict[str, int]:
        """How many velocity commands each base received."""
        return {r: b.commands for r, b in self.bases.items()}

    def close(self, timeout: float = 2.0) -> None:
        """Stop spinning and release every node (idempotent, bounded by ``timeout``)."""
        self._stopping.set()
        if self._executor is not None:
            self._executor.wake()
        if self._thread is not None:
            self._thread.join(timeout)
        if self._thread is None or not self._thread.is_alive():
            if self._executor is not None:
                self._executor.shutdown(timeout_sec=0.5)
            for b in self.bases.values():
                b.node.destroy_node()
        if self.ctx is not None:
            self.ctx.try_shutdown()
        self._executor = None
        self.bases = {}
