"""One robot's rclpy node, spun on a thread of its own: ``cmd_vel`` out; odometry (its own and its
teammates') and an optional laser scan in.

The executor thread only converts each message to bite's units and stores it in a slot (latest
wins: one for the robot's odometry, one per teammate, one for the scan), then wakes the agent's
loop through a :class:`~bite.robots.ros2.bridge.Wakeup`; memory stays bounded at any rate.
Odometry is taken raw and read by :mod:`bite.robots.ros2.cdr`, commands go out serialized, and
the executor is rclpy's events executor where it has one: together they cut the CPU of reading
three 20 Hz odometry topics to about a third (``bench/ros2.py``).

QoS follows ROS 2's conventions: commands are reliable (depth 10, as ``teleop_twist_keyboard``
and Nav2 publish them); odometry is read best-effort, which matches a reliable publisher
(``diff_drive_controller``) as well as a best-effort one (simulator bridges); scans with the
sensor-data profile.

:meth:`Link.close` zeroes the velocity (waiting, bounded, for the base to acknowledge it), stops
the thread and joins it, then destroys the node and shuts its context down.
"""

from __future__ import annotations

import asyncio
import math
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

from . import cdr
from .bridge import Wakeup
from .geometry import M, Pose, yaw
from .runtime import load, open_context

__all__ = ["Link", "Odom", "Scan"]


@dataclass(frozen=True, slots=True)
class Odom:
    """One odometry message, in bite's units, and when it arrived (``time.monotonic()``)."""

    pose: Pose
    frame: str
    forward: float  # mm/s, the body's reported velocity
    turn: float  # rad/s
    received: float


@dataclass(frozen=True, slots=True)
class Scan:
    """A laser scan reduced to what taskwork reads: the nearest return ahead and anywhere (mm)."""

    ahead: float
    nearest: float
    received: float


def node_name(robot: str) -> str:
    """A valid ROS node name for ``robot``'s agent."""
    return "bite_" + "".join(c if c.isalnum() or c == "_" else "_" for c in robot)


class Link:
    """The node of one robot in its own context and domain (blocking methods: call them in a
    worker thread, never on the loop)."""

    def __init__(
        self,
        robot: str,
        namespace: str,
        domain: int,
        *,
        peers: Mapping[str, str],
        scan: bool,
        resend: float,
        loop: asyncio.AbstractEventLoop,
        on_update: Callable[[], None],
    ) -> None:
        self.robot = robot
        self.namespace = namespace
        self.domain = domain
        self._peer_topics = dict(peers)
        self._scan_wanted = scan
        self._resend = resend
        self.wakeup = Wakeup(loop, on_update)
        self._lock = threading.Lock()
        self.own: Odom | None = None
        self.peers: dict[str, Odom] = {}
        self.scan: Scan | None = None
        self.odom_count = 0
        self.peer_count = 0
        self.sent = 0
        self.garbled = 0  # odometry that could not be read (dropped)
        self.failure: BaseException | None = None
        self._cmd = (0.0, 0.0)
        self._sent_at = 0.0
        self._deserialize: Callable[[bytes], Any] = lambda raw: None
        self._ctx: Any = None
        self._node: Any = None
        self._pub: Any = None
        self._executor: Any = None
        self._thread: threading.Thread | None = None
        self._stopping = threading.Event()
        self._life = threading.Lock()  # open and close never overlap (a start cancelled midway)

    @property
    def odom_topic(self) -> str:
        """The robot's odometry topic, fully qualified."""
        return f"{self.namespace.rstrip('/')}/odom"

    def open(self) -> None:
        """Create the context, node, publisher and subscriptions, and start spinning (what
        rclpy raises goes through; :meth:`close` then releases what was made)."""
        with self._life:
            self._open()

    def _open(self) -> None:
        load()
        from geometry_msgs.msg import Twist
        from nav_msgs.msg import Odometry
        from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
        from rclpy.serialization import deserialize_message
        from sensor_msgs.msg import LaserScan

        def deserialize(raw: bytes) -> Any:
            return deserialize_message(raw, Odometry)

        self._deserialize = deserialize
        self._ctx = open_context(self.domain)
        node = self._node = _node(node_name(self.robot), self.namespace, self._ctx)
        self._pub = node.create_publisher(Twist, "cmd_vel", QoSProfile(depth=10))
        odom_qos = QoSProfile(depth=5, history=HistoryPolicy.KEEP_LAST, reliability=ReliabilityPolicy.BEST_EFFORT)
        # raw: the bytes, read by bite.robots.ros2.cdr (a Python message object costs more than the rest)
        node.create_subscription(Odometry, "odom", self._on_odom, odom_qos, raw=True)
        for peer, topic in self._peer_topics.items():
            node.create_subscription(Odometry, topic, lambda m, p=peer: self._on_peer(p, m), odom_qos, raw=True)
        if self._scan_wanted:
            node.create_subscription(LaserScan, "scan", self._on_scan, qos_profile_sensor_data)
        self._executor = executor(self._ctx)
        self._executor.add_node(node)
        self._thread = threading.Thread(target=self._spin, name=f"rclpy-{self.robot}", daemon=True)
        self._thread.start()

    def publishers(self) -> int:
        """How many publishers the graph knows on the robot's odometry topic."""
        return int(self._node.count_publishers(self.odom_topic)) if self._node is not None else 0

    def command(self, forward: float, turn: float) -> None:
        """Publish a velocity: ``forward`` mm/s, ``turn`` rad/s (thread-safe, a few microseconds)."""
        self._cmd = (forward, turn)
        self._publish(forward, turn)

    def close(self, timeout: float = 2.0) -> None:
        """Zero the velocity, stop spinning, release everything (idempotent, bounded by ``timeout``
        once an :meth:`open` in progress has finished)."""
        with self._life:
            self._close(timeout)

    def _close(self, timeout: float) -> None:
        deadline = time.monotonic() + timeout
        if self._pub is not None and self._ctx is not None and self._ctx.ok():
            self._cmd = (0.0, 0.0)
            self._publish(0.0, 0.0)
            from rclpy.duration import Duration

            try:
                self._pub.wait_for_all_acked(Duration(seconds=max(0.0, min(0.5, deadline - time.monotonic()))))
            except Exception:  # best effort: the base may be gone already
                pass
        self._stopping.set()
        if self._executor is not None:
            self._executor.wake()
        if self._thread is not None:
            self._thread.join(max(0.1, deadline - time.monotonic()))
        if self._thread is None or not self._thread.is_alive():
            if self._executor is not None:
                self._executor.shutdown(timeout_sec=0.5)
            if self._node is not None:
                self._node.destroy_node()
        if self._ctx is not None:
            self._ctx.try_shutdown()
        self._executor = self._node = self._pub = None

    # -- the executor thread -----------------------------------------------------------------

    def _spin(self) -> None:
        from rclpy.executors import ExternalShutdownException

        try:
            while not self._stopping.is_set() and self._ctx.ok():
                self._executor.spin_once(timeout_sec=0.5)
        except ExternalShutdownException:
            pass
        except Exception as exc:  # handed to the loop, which raises it
            if not self._stopping.is_set():
                self.failure = exc
                self.wakeup.notify()

    def _publish(self, forward: float, turn: float) -> None:
        pub = self._pub
        if pub is not None:
            pub.publish(cdr.twist(forward / M, turn))
            self.sent += 1
            self._sent_at = time.monotonic()

    def keep_moving(self) -> None:
        """Publish the last command again if it moves the base and is older than ``resend`` (on
        each odometry: a base that stops sending odometry gets no more commands, and stops by its
        own command timeout)."""
        if self._cmd != (0.0, 0.0) and time.monotonic() - self._sent_at >= self._resend:
            self._publish(*self._cmd)

    def _odom(self, raw: bytes) -> Odom | None:
        fields = cdr.odometry(raw)
        if fields is None:  # an encapsulation the fast path does not read: rclpy's own way
            try:
                fields = _fields(self._deserialize(raw))
            except Exception:  # a message that cannot be read is counted and dropped
                self.garbled += 1
                return None
        frame, x, y, qx, qy, qz, qw, vx, wz, _stamp = fields
        return Odom(Pose(x * M, y * M, yaw(qx, qy, qz, qw)), frame, vx * M, wz, time.monotonic())

    def _on_odom(self, raw: bytes) -> None:
        odom = self._odom(raw)
        if odom is None:
            return
        with self._lock:
            self.own = odom
            self.odom_count += 1
        self.wakeup.notify()

    def _on_peer(self, peer: str, raw: bytes) -> None:
        odom = self._odom(raw)
        if odom is None:
            return
        with self._lock:
            self.peers[peer] = odom
            self.peer_count += 1

    def _on_scan(self, msg: Any) -> None:
        ahead = nearest = math.inf
        a = msg.angle_min
        for r in msg.ranges:
            if msg.range_min <= r <= msg.range_max:
                nearest = min(nearest, r)
                if abs(a) <= math.radians(30):
                    ahead = min(ahead, r)
            a += msg.angle_increment
        with self._lock:
            self.scan = Scan(ahead * M, nearest * M, time.monotonic())

    def snapshot(self) -> tuple[Odom | None, dict[str, Odom], Scan | None]:
        """What the node holds now: the robot's odometry, its teammates', the scan."""
        with self._lock:
            return self.own, dict(self.peers), self.scan


def _node(name: str, namespace: str, ctx: Any) -> Any:
    from rclpy.node import Node

    # no parameter services and no /rosout: an agent's node only moves a base and reads it
    return Node(name, namespace=namespace, context=ctx, start_parameter_services=False, enable_rosout=False)


def executor(ctx: Any) -> Any:
    """rclpy's events executor (its loop in C++: half the CPU per message of the Python one), or
    the single-threaded one where this rclpy has none."""
    try:
        from rclpy.experimental.events_executor import EventsExecutor
    except ImportError:
        from rclpy.executors import SingleThreadedExecutor

        return SingleThreadedExecutor(context=ctx)
    return EventsExecutor(context=ctx)


def _fields(msg: Any) -> cdr.OdometryFields:
    p = msg.pose.pose
    q = p.orientation
    t = msg.twist.twist
    stamp = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
    return msg.header.frame_id, p.position.x, p.position.y, q.x, q.y, q.z, q.w, t.linear.x, t.angular.z, stamp
