"""The behavior-management kernel: graph, hierarchy, stack, Algorithm 1, interaction runner.

Self-contained: it imports nothing from the rest of bite and knows nothing of Zenoh, robots or
the world model; those reach it through the small interfaces defined here (``ChannelFactory``,
``ConditionLink``, ``Atomic``, ``Observer``).
"""

from .conditions import Condition, ConditionSyntaxError, Value, parse_condition
from .control import Control
from .errors import (
    BiteError,
    InteractionError,
    InteractionFailed,
    InteractionTimeout,
    InterruptAbort,
    ProtocolError,
    TaskworkError,
    origin,
)
from .graph import POINT_KINDS, RESUMES, Behavior, BehaviorGraph, Interrupt, Point, PointKind, Resume
from .hierarchy import WHOLE_TEAM, TeamHierarchy
from .interaction import (
    AllocateResult,
    Channel,
    ChannelFactory,
    DecideResult,
    Interaction,
    InteractionContext,
    MembersChanged,
    NoState,
    Result,
    Step,
    TerminateResult,
)
from .interfaces import DECISION, Atomic, Collaborators, ConditionLink, Inbox, Observer, Resolver, Truths
from .preempt import Alarm, AlarmLink
from .rules import allocate_by_ids, first_enabled
from .run import GraphRun, InteractionRun
from .stack import BehaviorStack, Frame

__all__ = [
    "DECISION",
    "POINT_KINDS",
    "RESUMES",
    "WHOLE_TEAM",
    "Alarm",
    "AlarmLink",
    "AllocateResult",
    "Atomic",
    "Behavior",
    "BehaviorGraph",
    "BehaviorStack",
    "BiteError",
    "Channel",
    "ChannelFactory",
    "Collaborators",
    "Condition",
    "ConditionLink",
    "ConditionSyntaxError",
    "Control",
    "DecideResult",
    "Frame",
    "GraphRun",
    "Inbox",
    "Interaction",
    "InteractionContext",
    "InteractionError",
    "InteractionFailed",
    "InteractionRun",
    "InteractionTimeout",
    "Interrupt",
    "InterruptAbort",
    "MembersChanged",
    "NoState",
    "Observer",
    "Point",
    "PointKind",
    "ProtocolError",
    "Resolver",
    "Result",
    "Resume",
    "Step",
    "TaskworkError",
    "TeamHierarchy",
    "TerminateResult",
    "Truths",
    "Value",
    "allocate_by_ids",
    "first_enabled",
    "origin",
    "parse_condition",
]
