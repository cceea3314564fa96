"""Loading rclpy (lazily: only a ROS 2 robot needs it) and opening a context of one's own.

Each driver, and each simulated fleet, runs its own ``rclpy.Context`` in the ROS domain it was
given, with rclpy's own signal handlers off: the agent's loop owns SIGINT and SIGTERM, and shuts
the context down itself (so Ctrl-C never ends in a traceback from rclpy's handler).
"""

from __future__ import annotations

import os
from types import ModuleType
from typing import Any

from ...errors import ConfigError

__all__ = ["EXTRA", "check", "domain_of", "load", "open_context"]

EXTRA = "pip install 'bite[ros2]' (the ROS 2 wheels: rclpy, geometry_msgs, nav_msgs, sensor_msgs)"


def check() -> str | None:
    """None when rclpy and the message packages import here, else one line saying what to install."""
    try:
        load()
    except ConfigError as exc:
        return str(exc)
    return None


def load() -> ModuleType:
    """rclpy, with the message packages the driver uses; :class:`ConfigError` saying what to
    install when they are missing (or do not load)."""
    try:
        import geometry_msgs.msg  # noqa: F401
        import nav_msgs.msg  # noqa: F401
        import rclpy
        import sensor_msgs.msg  # noqa: F401
    except ImportError as exc:
        missing = getattr(exc, "name", None) or str(exc)
        raise ConfigError(f"the ros2 driver needs the ROS 2 client library ({missing} is missing): {EXTRA}") from None
    return rclpy


def domain_of(domain: int | None) -> int:
    """The ROS domain: the one given, else ``ROS_DOMAIN_ID``, else 0 (as ROS 2 itself does)."""
    if domain is not None:
        return domain
    raw = os.environ.get("ROS_DOMAIN_ID", "").strip()
    if not raw:
        return 0
    if not raw.isdigit() or int(raw) > 232:
        raise ConfigError(f"ROS_DOMAIN_ID={raw!r} is not a ROS domain (0 to 232)")
    return int(raw)


def open_context(domain: int) -> Any:
    """A fresh, initialised ``rclpy.Context`` in ``domain`` (rclpy's signal handlers off)."""
    rclpy = load()
    from rclpy.signals import SignalHandlerOptions

    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=domain, signal_handler_options=SignalHandlerOptions.NO)
    return ctx
