"""Recordings: a mission's traffic in an MCAP file, read back, replayed, inspected.

:class:`Recorder` writes what a :class:`~bite.bus.Tap` sees (and local fact changes) as JSON
messages on JSON-schema channels, so Foxglove opens the file and plots its fields;
:func:`read_events` and :func:`replay_events` give the events back as the Tap yielded them;
:func:`inspect_recording` summarizes decisions, agreement, message counts and timing.
"""

from .channels import DECISION, FACT, INFORM, MEMBERSHIP, POSE, PROTOCOL, STATE
from .inspection import DecisionSummary, Inspection, RobotSummary, format_inspection, inspect_recording
from .reader import FactChange, Recording, is_complete, read_events, replay_events
from .recorder import PROFILE, Recorder, record

__all__ = [
    "DECISION",
    "FACT",
    "INFORM",
    "MEMBERSHIP",
    "POSE",
    "PROFILE",
    "PROTOCOL",
    "STATE",
    "DecisionSummary",
    "FactChange",
    "Inspection",
    "Recorder",
    "Recording",
    "RobotSummary",
    "format_inspection",
    "inspect_recording",
    "is_complete",
    "read_events",
    "record",
    "replay_events",
]
