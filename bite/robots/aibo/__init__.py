"""The Sony AIBO: the Tekkotsu remote-control adapter, and a faithful simulated AIBO.

:class:`AiboDriver` implements :class:`bite.robots.Driver` over Tekkotsu's TCP servers;
:class:`SimAibo` serves the same protocol, quirks included, from a shared 2D world.
"""

from .adapter import AiboDriver, AiboStats, ScaledClock
from .fleet import FleetConfig, SimFleet, free_block, marker_colors
from .protocol import FLAVORS, MODELS, PORTS, Model, Ports, WorldState, decode_worldstate, encode_worldstate
from .simulator import SimAibo, SimCounters, loopback_host

__all__ = [
    "FLAVORS",
    "MODELS",
    "PORTS",
    "AiboDriver",
    "AiboStats",
    "FleetConfig",
    "Model",
    "Ports",
    "ScaledClock",
    "SimAibo",
    "SimCounters",
    "SimFleet",
    "WorldState",
    "decode_worldstate",
    "encode_worldstate",
    "free_block",
    "loopback_host",
    "marker_colors",
]
