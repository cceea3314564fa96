"""The ROS 2 driver's options (``driver: {kind: ros2, ...}`` in a spec, ``--ros-*`` flags).

Validated by msgspec where the seam decodes a driver's options; :func:`problems` adds what the
types cannot say (a namespace or topic that is not a valid ROS name).
"""

from __future__ import annotations

import re
from typing import Annotated, Literal

import msgspec

__all__ = ["Ros2Options", "namespace_of", "problems"]

Seconds = Annotated[float, msgspec.Meta(gt=0, le=600)]
_NAME = re.compile(r"^/?[A-Za-z_][A-Za-z0-9_]*(/[A-Za-z_][A-Za-z0-9_]*)*$")


class Ros2Options(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """A ROS 2 base: ``cmd_vel`` (geometry_msgs/Twist) out, ``odom`` (nav_msgs/Odometry) in."""

    namespace: str = ""  # the robot's topics live under it; "" means "/" + the robot's id
    domain: Annotated[int, msgspec.Meta(ge=0, le=232)] | None = None  # None: ROS_DOMAIN_ID, else 0
    peers: Literal["odom", "none"] = "odom"  # teammates seen from their own odometry, or not at all
    peer_topic: str = "/{robot}/odom"  # where teammate {robot} publishes its odometry
    frame: str = "map"  # the frame every odometry must be in (the shared one)
    scan: bool = False  # also read <namespace>/scan (sensor_msgs/LaserScan) for obstacles
    fov_deg: Annotated[float, msgspec.Meta(gt=0, le=360)] = 240.0  # teammates seen within this field of view
    sight: Annotated[float, msgspec.Meta(gt=0)] = 5000.0  # mm: ... and this range
    forward: Annotated[float, msgspec.Meta(gt=0)] = 220.0  # mm/s: commands are clamped to these
    turn: Annotated[float, msgspec.Meta(gt=0)] = 2.84  # rad/s
    timeout: Seconds = 5.0  # the first odometry must arrive within this
    lost_after: Seconds = 2.0  # no odometry for this long: the robot is gone
    resend: Seconds = 0.1  # a moving command is published again this often (bases with a cmd_vel timeout)


def namespace_of(options: Ros2Options, robot: str) -> str:
    """The robot's namespace, absolute: the option's, or "/" + the robot's id."""
    ns = options.namespace or f"/{robot}"
    return ns if ns.startswith("/") else f"/{ns}"


def problems(options: Ros2Options, robot: str) -> list[str]:
    """What is wrong with ``options`` for ``robot`` beyond the types: names ROS would refuse."""
    out = []
    ns = namespace_of(options, robot)
    if ns != "/" and not _NAME.match(ns):
        what = "the namespace" if options.namespace else f"the default namespace (from robot id {robot!r})"
        out.append(
            f"$.driver.namespace: {what} {ns!r} is not a valid ROS name (letters, digits, _ and /;"
            " a part may not start with a digit)"
        )
    if options.peers == "odom":
        try:
            topic = options.peer_topic.format(robot="r")
        except (KeyError, IndexError, ValueError):
            topic = ""
        if "{robot}" not in options.peer_topic or not _NAME.match(topic):
            out.append(f"$.driver.peer_topic: {options.peer_topic!r} must be a ROS topic name holding {{robot}}")
    if options.frame and not re.match(r"^[A-Za-z0-9_/]+$", options.frame):
        out.append(f"$.driver.frame: {options.frame!r} is not a frame id")
    return out
