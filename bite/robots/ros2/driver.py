"""The ROS 2 driver: a bite robot that is a ROS 2 base, through the real ROS 2 client library.

Velocities go out as ``geometry_msgs/Twist`` on ``<namespace>/cmd_vel`` (m/s and rad/s; a
differential-drive base cannot strafe, so the sideways component is dropped, and counted);
readings come from ``nav_msgs/Odometry`` on ``<namespace>/odom``, one per odometry message, in
bite's units (mm, rad). Teammates are seen from their own odometry (``/<id>/odom`` by default)
when it is in the robot's frame: range and bearing, within the field of view and range the
options give. With ``scan`` on, ``sensor_msgs/LaserScan`` on ``<namespace>/scan`` adds
``sensor_scan_ahead`` and ``sensor_scan_nearest`` (mm) to the reading's sensors.

Errors, each one line: :meth:`Ros2Driver.start` raises :class:`~bite.errors.RobotUnavailable`
when no odometry arrives within ``timeout`` (naming the topic, the domain and the namespace, and
how to list the topics), :class:`~bite.errors.ConfigError` when the odometry is not in the shared
frame; :meth:`Ros2Driver.next_reading` raises :class:`~bite.errors.RobotUnavailable` when the
odometry stops for ``lost_after`` seconds (the base is gone) or rclpy's thread failed.
Cancellation of either leaves nothing running once :meth:`Ros2Driver.close` has run.
"""

from __future__ import annotations

import asyncio
import math
from collections.abc import Sequence

import structlog

from ...errors import ConfigError, RobotUnavailable
from ..driver import Clock, DriverBase, Reading, WallClock
from .geometry import Pose, sightings
from .link import Link
from .options import Ros2Options, namespace_of
from .runtime import domain_of

__all__ = ["Ros2Driver"]

_log = structlog.get_logger("bite.robots.ros2")


class ScaledClock:
    """Wall time running ``speed`` times faster (a simulated base of a faster run)."""

    def __init__(self, speed: float) -> None:
        self.speed = speed

    def now(self) -> float:
        return asyncio.get_running_loop().time() * self.speed

    async def sleep(self, seconds: float) -> None:
        await asyncio.sleep(max(0.0, seconds) / self.speed)


def _clamp(v: float, lim: float) -> float:
    return 0.0 if math.isnan(v) else max(-lim, min(lim, v))


class Ros2Driver(DriverBase):
    """One ROS 2 base (real, or a base of ``bite ros2-sim``)."""

    def __init__(self, robot: str, options: Ros2Options, *, teammates: Sequence[str] = (), speed: float = 1.0) -> None:
        self.robot = robot
        self.options = options
        self.namespace = namespace_of(options, robot)
        self.domain = domain_of(options.domain)
        self.capabilities = frozenset({"odometry", "laser"} if options.scan else {"odometry"})
        self._peers = (
            {t: options.peer_topic.format(robot=t) for t in teammates if t != robot} if options.peers == "odom" else {}
        )
        self._clock: Clock = WallClock() if speed == 1.0 else ScaledClock(speed)
        self._latest = Reading(0.0, 0.0, 0.0, 0.0)
        self._fresh = asyncio.Event()
        self._link: Link | None = None
        self._counted: Link | None = None  # the closed link, for figures()
        self._odd_frames: set[str] = set()  # teammates whose odometry is in another frame (told once)
        self.readings = 0
        self.strafe_dropped = 0

    @property
    def clock(self) -> Clock:
        """Wall time (scaled by the run's speed when a simulated base runs faster)."""
        return self._clock

    @property
    def odom_topic(self) -> str:
        """The odometry topic this driver reads."""
        return f"{self.namespace.rstrip('/')}/odom"

    async def start(self) -> None:
        """Start the node and wait (up to ``timeout``) for the first odometry in the shared frame."""
        loop = asyncio.get_running_loop()
        link = Link(
            self.robot,
            self.namespace,
            self.domain,
            peers=self._peers,
            scan=self.options.scan,
            resend=self.options.resend,
            loop=loop,
            on_update=self._on_update,
        )
        self._link = link
        try:
            async with asyncio.timeout(self.options.timeout + 10.0):
                await asyncio.to_thread(link.open)
        except TimeoutError:
            raise RobotUnavailable(f"ROS 2 robot {self.robot}: rclpy did not start") from None
        except Exception as exc:  # rclpy's own errors stop here, said in one line
            await self.close()
            raise RobotUnavailable(f"ROS 2 robot {self.robot}: rclpy could not start its node: {exc}") from None
        try:
            async with asyncio.timeout(self.options.timeout):
                while link.own is None and link.failure is None:
                    self._fresh.clear()
                    await self._fresh.wait()
        except TimeoutError:
            publishers = link.publishers()
            await self.close()
            raise RobotUnavailable(self._silent(publishers)) from None
        own = link.own
        if own is None:
            await self.close()
            raise RobotUnavailable(f"ROS 2 robot {self.robot}: rclpy failed: {link.failure!r}")
        if self.options.frame and own.frame != self.options.frame:
            await self.close()
            raise ConfigError(
                f"ROS 2 robot {self.robot}: odometry on {self.odom_topic} is in frame {own.frame!r}, not the"
                f" shared frame {self.options.frame!r}: localise the robots in one frame, or set the driver's"
                f" frame option to {own.frame!r} (with peers none when the robots do not share it)"
            )
        _log.info("ros2_connected", namespace=self.namespace, domain=self.domain, frame=own.frame)

    def _silent(self, publishers: int) -> str:
        where = f"(ROS domain {self.domain}, namespace {self.namespace})"
        lister = f"`ROS_DOMAIN_ID={self.domain} ros2 topic list` (or `bite ros2-topics --domain {self.domain}`)"
        if publishers:
            return (
                f"ROS 2 robot {self.robot}: {publishers} publisher(s) on {self.odom_topic} but no odometry within"
                f" {self.options.timeout:g} s {where}: check its type is nav_msgs/msg/Odometry with"
                f" `ros2 topic info -v {self.odom_topic}`"
            )
        return (
            f"ROS 2 robot {self.robot}: no publisher on {self.odom_topic} after {self.options.timeout:g} s {where};"
            f" is the robot up, in this domain and namespace? list its topics with {lister}"
        )

    async def close(self) -> None:
        """Zero the velocity and release the node (bounded; idempotent)."""
        link, self._link = self._link, None
        if link is not None:
            self._counted = link  # its counters stay readable: a run's figures are taken after the close
            await asyncio.to_thread(link.close, 1.5)

    def walk(self, forward: float, strafe: float, turn: float) -> None:
        """Body velocities (mm/s, mm/s, rad/s), clamped; a base cannot strafe: ``strafe`` is dropped."""
        if strafe and not math.isnan(strafe):
            self.strafe_dropped += 1
        if self._link is not None:
            self._link.command(_clamp(forward, self.options.forward), _clamp(turn, self.options.turn))

    def head(self, pan: float, tilt: float = 0.0) -> None:
        """A base has no head (its capabilities say so): nothing moves."""

    def stop(self) -> None:
        """Zero the velocity now."""
        if self._link is not None:
            self._link.command(0.0, 0.0)

    @property
    def latest(self) -> Reading:
        """The most recent reading."""
        return self._latest

    async def next_reading(self) -> Reading:
        """The next odometry's reading; :class:`RobotUnavailable` when none comes for ``lost_after`` s."""
        self._check()
        self._fresh.clear()
        try:
            async with asyncio.timeout(self.options.lost_after):
                await self._fresh.wait()
        except TimeoutError:
            raise RobotUnavailable(
                f"ROS 2 robot {self.robot}: no odometry on {self.odom_topic} for {self.options.lost_after:g} s"
                f" (ROS domain {self.domain}): the base is gone"
            ) from None
        self._check()
        return self._latest

    def _check(self) -> None:
        link = self._link
        if link is None:
            raise RobotUnavailable(f"ROS 2 robot {self.robot}: the driver is closed")
        if link.failure is not None:
            raise RobotUnavailable(f"ROS 2 robot {self.robot}: rclpy failed: {link.failure!r}")

    def figures(self, wall_s: float) -> dict[str, float]:
        """Odometry and commands per second over ``wall_s``, and wake-ups folded into one."""
        link = self._link or self._counted
        if link is None or wall_s <= 0:
            return {}
        return {
            "ros2.odom_per_s": round(link.odom_count / wall_s, 1),
            "ros2.cmd_per_s": round(link.sent / wall_s, 1),
            "ros2.coalesced": float(link.wakeup.coalesced),
        }

    def _on_update(self) -> None:
        """On the loop: turn the node's latest messages into a reading."""
        link = self._link
        if link is None:
            return
        own, peers, scan = link.snapshot()
        if own is None:
            self._fresh.set()  # a failure to report
            return
        seen: dict[str, Pose] = {}
        for peer, odom in peers.items():
            if odom.frame == own.frame:
                if own.received - odom.received <= self.options.lost_after:
                    seen[peer] = odom.pose
            elif peer not in self._odd_frames:
                self._odd_frames.add(peer)
                _log.warning("ros2_peer_frame", peer=peer, frame=odom.frame, expected=own.frame)
        sensors: dict[str, float] = {}
        if scan is not None:
            near = {"sensor_scan_ahead": scan.ahead, "sensor_scan_nearest": scan.nearest}
            sensors = {k: v for k, v in near.items() if math.isfinite(v)}
        p = own.pose
        self._latest = Reading(
            self._clock.now(),
            p.x,
            p.y,
            p.heading,
            seen=sightings(p, seen, fov=math.radians(self.options.fov_deg), sight=self.options.sight),
            sensors=sensors,
        )
        self.readings += 1
        link.keep_moving()
        self._fresh.set()
