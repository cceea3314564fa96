"""The Sony AIBO: the Tekkotsu remote-control adapter, and a faithful simulated AIBO.

:class:`AiboDriver` implements :class:`bite.robots.Driver` over Tekkotsu's TCP servers;
:class:`SimAibo` serves the same protocol, quirks included, from a shared 2D world.
"""

from .adapter import AiboDriver, AiboStats, ScaledClock
from .fleet import FleetConfig, SimFleet, free_block, marker_colors
from .menu import Control, Menu, Server
from .protocol import (
    FLAVORS,
    MODELS,
    PORTS,
    SPEEDS,
    Model,
    Ports,
    Speeds,
    WorldState,
    decode_worldstate,
    encode_worldstate,
)
from .simulator import SimAibo, SimCounters, loopback_host

__all__ = [
    "FLAVORS",
    "MODELS",
    "PORTS",
    "SPEEDS",
    "AiboDriver",
    "AiboStats",
    "Control",
    "FleetConfig",
    "Menu",
    "Model",
    "Ports",
    "ScaledClock",
    "Server",
    "SimAibo",
    "SimCounters",
    "SimFleet",
    "Speeds",
    "WorldState",
    "decode_worldstate",
    "encode_worldstate",
    "free_block",
    "loopback_host",
    "marker_colors",
]
