"""Robots: the driver interface taskwork uses, and the drivers behind it.

Robots know nothing of teams. :class:`KinematicWorld` is the foundation's simple simulated world;
``bite.robots.aibo`` will hold the Tekkotsu AIBO adapter and its simulator.
"""

from .driver import Clock, Driver, Reading, Sighting, WallClock
from .kinematic import KinematicDriver, KinematicWorld, Limits

__all__ = ["Clock", "Driver", "KinematicDriver", "KinematicWorld", "Limits", "Reading", "Sighting", "WallClock"]
