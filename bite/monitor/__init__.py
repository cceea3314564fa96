"""The live monitor: a local web page that shows a team as it runs (or as a recording replays).

:class:`MonitorState` folds the mission's events into the page's view; :class:`MonitorServer`
serves it (aiohttp, websocket updates, every asset from the package); :func:`serve_monitor` ties
them to any async iterator of :class:`~bite.bus.Event`, and :func:`tap_events` is the live one,
from a read-only :class:`~bite.bus.Tap`. :func:`monitored` runs a team with its monitor beside
it (``bite run --monitor``).
"""

from __future__ import annotations

from .live import monitored
from .server import MAX_CLIENTS, MonitorError, MonitorServer, serve_monitor, tap_events
from .state import DecisionView, MonitorState, RobotView

__all__ = [
    "MAX_CLIENTS",
    "DecisionView",
    "MonitorError",
    "MonitorServer",
    "MonitorState",
    "RobotView",
    "monitored",
    "serve_monitor",
    "tap_events",
]
