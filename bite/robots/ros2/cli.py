"""``bite-agent``'s ROS 2 flags, turned into the driver's options."""

from __future__ import annotations

from typing import Any

__all__ = ["options_from_flags"]


def options_from_flags(
    *, ros_namespace: str | None = None, ros_domain: int | None = None, ros_peers: str | None = None, **_: Any
) -> dict[str, Any]:
    """The options dict of ``--ros-namespace NS --ros-domain N --ros-peers odom|none`` (flags left
    out keep the driver's defaults; validation is the seam's)."""
    out: dict[str, Any] = {}
    if ros_namespace is not None:
        out["namespace"] = ros_namespace
    if ros_domain is not None:
        out["domain"] = ros_domain
    if ros_peers is not None:
        out["peers"] = ros_peers
    return out
