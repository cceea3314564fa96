"""bite: the Bar Ilan Teamwork Engine for robot teams, on Zenoh.

Users write a team task as data (a spec file) and taskwork classes for its atomic behaviors; the
runtime does all the coordination. The names a user may touch are listed in ``__all__``.
"""

from .errors import (
    BiteError,
    ClosedError,
    InteractionError,
    InteractionFailed,
    InteractionTimeout,
    PeerLostError,
    Problem,
    ProtocolError,
    RobotUnavailable,
    SpecError,
    TaskworkError,
    WireError,
)
from .kernel import Interaction, InteractionContext, Step
from .robots import Driver, Reading, Sighting
from .spec import Team, json_schema, load_team
from .taskwork import TaskContext, Taskwork

__version__ = "0.1.0"

__all__ = [
    "BiteError",
    "ClosedError",
    "Driver",
    "Interaction",
    "InteractionContext",
    "InteractionError",
    "InteractionFailed",
    "InteractionTimeout",
    "PeerLostError",
    "Problem",
    "ProtocolError",
    "Reading",
    "RobotUnavailable",
    "Sighting",
    "SpecError",
    "Step",
    "TaskContext",
    "Taskwork",
    "TaskworkError",
    "Team",
    "WireError",
    "__version__",
    "json_schema",
    "load_team",
]
