"""ROS 2 robots, through the real ROS 2 client library (rclpy; the ``ros2`` extra).

:data:`DRIVER` is the ``ros2`` entry of the ``bite.drivers`` group: a :class:`Ros2Driver`
publishes ``geometry_msgs/Twist`` on ``<namespace>/cmd_vel`` and reads ``nav_msgs/Odometry`` on
``<namespace>/odom`` (teammates' poses from their own odometry), and its fleet simulates the
team's bases as rclpy nodes (:class:`Ros2Sim`, also ``bite ros2-sim``). Nothing here imports
rclpy until a ROS 2 robot is built: a machine without the wheels is told, in one line, which
extra to install.
"""

from __future__ import annotations

from typing import Any

from ...errors import ConfigError
from ..seam import Built, DriverContext, DriverPlugin
from .driver import Ros2Driver
from .fleet import Ros2Fleet, open_fleet
from .geometry import Pose, sightings
from .options import Ros2Options, namespace_of, problems
from .runtime import EXTRA, check
from .sim import BURGER, BaseLimits, Ros2Sim

__all__ = [
    "BURGER",
    "DRIVER",
    "EXTRA",
    "BaseLimits",
    "Pose",
    "Ros2Driver",
    "Ros2Fleet",
    "Ros2Options",
    "Ros2Sim",
    "check",
    "namespace_of",
    "open_fleet",
    "sightings",
]


def build(options: Any, ctx: DriverContext) -> Built:
    """The driver of ``ctx.robot``: ConfigError for a name ROS would refuse or missing wheels."""
    assert isinstance(options, Ros2Options)
    wrong = problems(options, ctx.robot)
    if wrong:
        raise ConfigError("; ".join(wrong))
    missing = check()
    if missing:
        raise ConfigError(missing)
    return Built(Ros2Driver(ctx.robot, options, teammates=ctx.robots, speed=ctx.speed))


DRIVER = DriverPlugin(
    name="ros2",
    options=Ros2Options,
    build=build,
    summary="a ROS 2 base through rclpy: Twist on <ns>/cmd_vel, Odometry from <ns>/odom (extra: ros2)",
    fleet=open_fleet,
    check=check,
)
