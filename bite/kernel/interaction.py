"""Social interaction behaviors: what a protocol is, what it sees, and what it returns.

An :class:`Interaction` is a behavior graph of atomic *steps* (classes deriving :class:`Step`),
run by the same :class:`~bite.kernel.control.Control` that runs the task, as a sub-task of the
point that called it. Its points may be bound to other interactions (recursive social
interactions). Steps talk through a :class:`Channel` scoped to the subteam of the point; they read
their inputs from the :class:`InteractionContext` and write ``ctx.result`` when done.

A protocol that cannot finish raises an :class:`~bite.kernel.errors.InteractionError`; the
kernel then applies the protocol's ``fallback`` (a local rule) if it has one.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Protocol

from .conditions import Value
from .graph import Behavior, BehaviorGraph, PointKind
from .hierarchy import TeamHierarchy

if TYPE_CHECKING:
    from .stack import Frame

__all__ = [
    "AllocateResult",
    "Channel",
    "ChannelFactory",
    "DecideResult",
    "Interaction",
    "InteractionContext",
    "MembersChanged",
    "Result",
    "Step",
    "TerminateResult",
]


@dataclass(frozen=True, slots=True)
class DecideResult:
    """The behavior the subteam selects next."""

    choice: str


@dataclass(frozen=True, slots=True)
class AllocateResult:
    """Which child each robot executes."""

    assignment: Mapping[str, str]


@dataclass(frozen=True, slots=True)
class TerminateResult:
    """A new child to run under the same parent, or None to go on with the chain."""

    next: str | None = None


Result = DecideResult | AllocateResult | TerminateResult


@dataclass(frozen=True, slots=True)
class MembersChanged:
    """Delivered by :meth:`Channel.receive` when a member of the subteam left or came back."""

    alive: frozenset[str]


class Channel(Protocol):
    """Messages of one decision instance among one subteam."""

    me: str
    instance: str

    async def send(self, message: Any) -> None:
        """Publish ``message`` (a wire struct of the protocol) to the subteam, self included."""

    async def receive(self) -> Any:
        """The next message of this instance, or :class:`MembersChanged`."""

    def alive(self) -> frozenset[str]:
        """The robots currently alive (liveliness), whole team."""

    def close(self) -> None:
        """Stop receiving; later messages of this instance are ignored."""


class ChannelFactory(Protocol):
    """Opens channels; implemented by the bus, or an in-memory fake in tests."""

    def open(self, subteam: str, instance: str) -> Channel:
        """A channel for ``instance`` among ``subteam``."""


@dataclass
class InteractionContext:
    """Everything a protocol's steps may read, and where they put the result."""

    protocol: str
    kind: PointKind
    instance: str
    me: str
    members: frozenset[str]  # alive members of the point's subteam when the instance opened
    subteam: str
    behavior: Behavior  # the behavior whose point this is
    channel: Channel
    candidates: tuple[str, ...] = ()  # decide: enabled next behaviors, in graph order
    children: tuple[Behavior, ...] = ()  # allocate: the complementary children
    attributes: Mapping[str, Mapping[str, Value]] = field(default_factory=dict)
    runs: Mapping[str, int] = field(default_factory=dict)  # how often each behavior has run
    facts: Mapping[str, Value] = field(default_factory=dict)  # this robot's world model, read-only
    blackboard: dict[str, Any] = field(default_factory=dict)
    team: TeamHierarchy | None = None  # the interaction's own hierarchy: who has which role
    result: Result | None = None


class Step:
    """An atomic interaction behavior. ``run`` returns when the step is done.

    Cancellation (the interaction timed out or was pre-empted) arrives as ``CancelledError``
    inside ``run``; let it propagate.
    """

    def __init__(self, ctx: InteractionContext, frame: Frame) -> None:
        self.ctx = ctx
        self.frame = frame

    async def run(self) -> None:
        """Do the step's work."""

    async def stop(self) -> None:
        """Called after the step was cancelled; release what it holds."""


@dataclass(frozen=True)
class Interaction:
    """A protocol: its graph of steps, the kind of point it serves, timeout and fallback."""

    name: str
    kind: PointKind
    graph: BehaviorGraph
    steps: Mapping[str, type[Step]]
    timeout: float = 5.0
    talks: bool = True
    fallback: Callable[[InteractionContext], Result | None] | None = None
    doc: str = ""

    def uses(self) -> set[str]:
        """Names of the interactions bound inside this one's graph."""
        return self.graph.protocols()
