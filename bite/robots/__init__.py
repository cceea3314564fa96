"""Robots: the driver interface taskwork uses, the seam drivers plug into, and bite's drivers.

Robots know nothing of teams. A driver is found by name (:func:`plugin`) through the
``bite.drivers`` entry-point group: ``kinematic`` (:class:`KinematicWorld`, bite's own simple
simulated world), ``aibo`` (``bite.robots.aibo``: the Tekkotsu adapter and its simulator), and
whatever else is installed. ``docs/drivers.md`` says how to write one.
"""

from .driver import Clock, Driver, DriverBase, Reading, Sighting, WallClock
from .kinematic import KinematicDriver, KinematicWorld, Limits
from .seam import (
    CAPABILITIES,
    Built,
    DriverChoice,
    DriverContext,
    DriverPlugin,
    Fleet,
    TeamContext,
    driver_names,
    driver_options,
    plugin,
    plugins,
    register,
)

__all__ = [
    "CAPABILITIES",
    "Built",
    "Clock",
    "Driver",
    "DriverBase",
    "DriverChoice",
    "DriverContext",
    "DriverPlugin",
    "Fleet",
    "KinematicDriver",
    "KinematicWorld",
    "Limits",
    "Reading",
    "Sighting",
    "TeamContext",
    "WallClock",
    "driver_names",
    "driver_options",
    "plugin",
    "plugins",
    "register",
]
