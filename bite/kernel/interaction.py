"""Social interaction behaviors: what a protocol is, what it sees, and what it returns.

An :class:`Interaction` is a behavior graph of atomic *steps* (classes deriving :class:`Step`),
run by the same :class:`~bite.kernel.control.Control` that runs the task, as a sub-task of the
point that called it. Its points may be bound to other interactions (recursive social
interactions). Steps talk through a :class:`Channel` scoped to the subteam of the point; they read
their inputs from the :class:`InteractionContext`, share what they learn through the protocol's
own typed *state* (``ctx.state``, one fresh object per instance, of the class the protocol
declares), and write ``ctx.result`` when done.

An :class:`Interaction` is checked when it is built, so a mistake in a protocol fails at import
with a :class:`~bite.kernel.errors.ProtocolError` naming the protocol, the node and the step
(see :mod:`.soundness`), never at run time with a ``KeyError``.

A protocol that cannot finish raises an :class:`~bite.kernel.errors.InteractionError`; the
kernel then applies the protocol's ``fallback`` (a local rule) if it has one.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Generic, Protocol

from typing_extensions import TypeVar

from .conditions import Value
from .graph import Behavior, BehaviorGraph, PointKind
from .hierarchy import TeamHierarchy
from .soundness import check_interaction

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
    "NoState",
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

S = TypeVar("S", default=Any)
"""The type of a protocol's shared state (``Any`` where code handles every protocol alike)."""


class NoState:
    """The state of a protocol whose steps share nothing."""

    __slots__ = ()

    def __repr__(self) -> str:
        return "NoState()"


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

    async def send_to(self, member: str, message: Any) -> None:
        """Publish ``message`` to ``member`` alone (a ballot to its caller, an acknowledgement)."""

    def expect(self, kind: type[Any], senders: set[str]) -> None:
        """A hint: the next receives wait for one ``kind`` message from each of ``senders``, so a
        channel may collect them and deliver them together; one that cannot do better ignores it."""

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


@dataclass(kw_only=True)
class InteractionContext(Generic[S]):
    """Everything a protocol's steps may read, their shared ``state``, and where the result goes."""

    protocol: str
    kind: PointKind
    instance: str
    me: str
    members: frozenset[str]  # alive members of the point's subteam when the instance opened
    subteam: str
    behavior: Behavior  # the behavior whose point this is
    channel: Channel
    state: S  # the protocol's own state, created once per instance (Interaction.new_state)
    candidates: tuple[str, ...] = ()  # decide: the next behaviors enabled *on this robot*, in graph order
    children: tuple[Behavior, ...] = ()  # allocate: the complementary children
    attributes: Mapping[str, Mapping[str, Value]] = field(default_factory=dict)
    runs: Mapping[str, int] = field(default_factory=dict)  # how often each behavior has run
    facts: Mapping[str, Value] = field(default_factory=dict)  # this robot's world model, read-only
    team: TeamHierarchy | None = None  # the interaction's own hierarchy: who has which role
    result: Result | None = None
    rejected: dict[str, int] = field(default_factory=dict)  # messages dropped, by "tag: why"

    @property
    def choices(self) -> tuple[str, ...]:
        """decide: every next behavior of the point, in graph order, whether its ``when`` holds or
        not: the same on every member. ``candidates`` is this robot's own enabled list, which
        differs between members whose world models differ; a rule that every member applies by
        itself (a symmetric protocol, a fallback) must read ``choices`` or what all members
        exchanged, or the members may commit different results. Empty at other points."""
        return self.behavior.next if self.kind == "decide" else ()

    def reject(self, tag: str, why: str) -> None:
        """Count a message of this instance that was dropped (wrong sender, invalid content)."""
        key = f"{tag}: {why}"
        self.rejected[key] = self.rejected.get(key, 0) + 1


class Step(Generic[S]):
    """An atomic interaction behavior over a protocol's state ``S``. ``run`` returns when done.

    Declare the state it works on as the type parameter (``class Tally(Step[Votes])``); the
    :class:`Interaction` checks when it is built that its ``state`` makes that type.
    Cancellation (the interaction timed out or was pre-empted) arrives as ``CancelledError``
    inside ``run``; let it propagate.
    """

    def __init__(self, ctx: InteractionContext[S], frame: Frame) -> None:
        self.ctx = ctx
        self.frame = frame

    @property
    def state(self) -> S:
        """The state this instance of the protocol shares among its steps (``ctx.state``)."""
        return self.ctx.state

    async def run(self) -> None:
        """Do the step's work."""

    async def stop(self) -> None:
        """Called after the step was cancelled; release what it holds."""


@dataclass(frozen=True)
class Interaction(Generic[S]):
    """A protocol: its graph of steps, their shared state, the kind of point it serves, timeout, fallback.

    ``steps`` maps each atomic node of ``graph`` to its step class; ``state`` makes the fresh
    state of one instance (a dataclass with defaults, typically). Building one checks the
    declaration and raises :class:`~bite.kernel.errors.ProtocolError` listing every mistake: a
    node without a step, a step naming no node, an edge to a missing node, a step written for
    another state type.
    """

    name: str
    kind: PointKind
    graph: BehaviorGraph
    steps: Mapping[str, type[Step[S]]]
    state: Callable[[], S] = NoState  # type: ignore[assignment]  # a protocol with no state
    timeout: float = 5.0
    talks: bool = True
    fallback: Callable[[InteractionContext[S]], Result | None] | None = None
    doc: str = ""
    single: str | None = field(default=None, init=False, repr=False, compare=False)
    """The graph's only node when the graph is one atomic step (no next, no points), else None."""
    chain: tuple[str, ...] = field(default=(), init=False, repr=False, compare=False)
    """Every node of the graph in order when it is a chain of atomic steps (each with at most one
    next behavior and no points: SF1's rule, SF8's cast then tally), else (): the kernel then runs
    the steps one after the other where they stand, without a nested run (the same semantics)."""

    def __post_init__(self) -> None:
        check_interaction(self.name, self.kind, self.graph, self.steps, self.state, self.timeout, Step)
        g = self.graph
        b = g[g.start]
        alone = len(g.behaviors) == 1 and b.atomic and not b.next and not b.points
        object.__setattr__(self, "single", g.start if alone else None)
        object.__setattr__(self, "chain", _chain(g))

    def new_state(self) -> S:
        """The fresh state of one instance of this protocol."""
        return self.state()

    def uses(self) -> set[str]:
        """Names of the interactions bound inside this one's graph."""
        return self.graph.protocols()


def _chain(graph: BehaviorGraph) -> tuple[str, ...]:
    """The nodes of ``graph`` from its start, if they form one chain of atomic steps without
    points that covers the whole graph; else ()."""
    order: list[str] = []
    name: str | None = graph.start
    while name is not None:
        b = graph[name]
        if not b.atomic or b.points or len(b.next) > 1 or name in order:
            return ()
        order.append(name)
        name = b.next[0] if b.next else None
    return tuple(order) if len(order) == len(graph.behaviors) else ()
