"""The bus: the only part of bite that imports zenoh.

Session setup (:class:`BusConfig`), the key-expression scheme (:class:`Keys`), wire messages
(:class:`Message`, whose subclasses register themselves, and :class:`Codec`), the batched
zenoh→asyncio bridge, membership by liveliness, and :class:`Bus`, one robot's connection to its team.
"""

from .alarms import Alarms
from .bus import Bus
from .keyexpr import Keys, chunk
from .membership import Membership
from .messages import (
    MAX_MESSAGE_BYTES,
    AlarmAck,
    AlarmMessage,
    Codec,
    Commits,
    DecisionRecord,
    Inform,
    Message,
    Preemption,
    RobotState,
    Stats,
    declared,
)
from .port import BusCounters, BusEvents
from .router import Router
from .session import BusConfig, free_port, open_session
from .tap import Event, Tap

__all__ = [
    "MAX_MESSAGE_BYTES",
    "AlarmAck",
    "AlarmMessage",
    "Alarms",
    "Bus",
    "BusConfig",
    "BusCounters",
    "BusEvents",
    "Codec",
    "Commits",
    "DecisionRecord",
    "Event",
    "Inform",
    "Keys",
    "Membership",
    "Message",
    "Preemption",
    "RobotState",
    "Router",
    "Stats",
    "Tap",
    "chunk",
    "declared",
    "free_port",
    "open_session",
]
