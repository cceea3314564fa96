"""Helpers to write interaction behaviors as behavior graphs of steps.

Graph builders (:func:`node`, :func:`chain`, :func:`roles`), the typed receive helpers
(:func:`receive_from`, :func:`receive_one`, :func:`exchange`: they return the message class you
ask for), :func:`role_holder` for protocols whose roles are allocated inside their own graph,
and two ready-made shapes (:func:`single_step`, :func:`allocate_by_exchange`).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Generic, TypeVar

from ..bus.messages import Message
from ..kernel import (
    Behavior,
    BehaviorGraph,
    InteractionContext,
    InteractionFailed,
    MembersChanged,
    NoState,
    Point,
    PointKind,
    ProtocolError,
    Step,
)
from ..kernel.interaction import Interaction, Result

__all__ = [
    "Shared",
    "allocate_by_exchange",
    "chain",
    "exchange",
    "most_votes",
    "node",
    "offer_problem",
    "one_of",
    "ordered_assignment",
    "receive_from",
    "receive_one",
    "role_holder",
    "roles",
    "single_step",
]

M = TypeVar("M", bound=Message)


def node(
    name: str,
    *,
    next: Sequence[str] = (),
    children: Sequence[str] = (),
    members: int | None = None,
    points: Mapping[PointKind, str] | None = None,
) -> Behavior:
    """A behavior of an interaction graph; ``points`` binds its own points to other interactions."""
    bound = {k: Point(k, v) for k, v in (points or {}).items()}
    return Behavior(name, team=True, next=tuple(next), children=tuple(children), points=bound, members=members)


def chain(*names: str) -> list[Behavior]:
    """Atomic steps run one after the other."""
    return [node(n, next=(names[i + 1],) if i + 1 < len(names) else ()) for i, n in enumerate(names)]


def single_step(
    name: str,
    kind: PointKind,
    step: type[Step[NoState]],
    *,
    talks: bool,
    doc: str,
    timeout: float = 5.0,
    fallback: Callable[[InteractionContext[NoState]], Result | None] | None = None,
) -> Interaction[NoState]:
    """An interaction whose graph is one atomic step (so it has no state to share)."""
    graph = BehaviorGraph([node("rule")], "rule")
    return Interaction(
        name, kind, graph, {"rule": step}, NoState, timeout=timeout, talks=talks, fallback=fallback, doc=doc
    )


Check = Callable[[M], str]


async def receive_from(
    ctx: InteractionContext[Any], kind: type[M], senders: set[str], *, valid: Check[M] | None = None
) -> dict[str, M]:
    """Collect one ``kind`` message from each of ``senders`` still alive, by sender.

    The wait set shrinks when members leave (liveliness), so this ends when every live sender has
    spoken; the interaction's timeout bounds it otherwise. Raises InteractionFailed if every
    sender is gone before anything arrived from them.

    A ``kind`` message from a robot not in ``senders`` (not entitled to send it in this instance),
    or one for which ``valid`` returns a reason, is dropped and counted (:meth:`~bite.kernel.
    InteractionContext.reject`); the wait goes on, so a forged or stale message never decides.
    """
    got: dict[str, M] = {}
    waiting = senders & ctx.channel.alive()  # a new set
    if senders and not waiting:
        raise InteractionFailed(ctx.protocol, ctx.instance, f"{', '.join(sorted(senders))} not alive")
    ctx.channel.expect(kind, waiting)  # a round: the bus may wake us once, when all are in
    missing = set(waiting)  # live senders not heard yet
    receive = ctx.channel.receive
    while missing:
        item = await receive()
        if isinstance(item, kind):
            sender = item.sender
            if sender in got:
                continue
            if sender not in senders:
                ctx.reject(str(kind.__struct_config__.tag), "sender not entitled")
                continue
            why = valid(item) if valid is not None else ""
            if why:
                ctx.reject(str(kind.__struct_config__.tag), why)
                continue
            got[sender] = item
            missing.discard(sender)
        elif isinstance(item, MembersChanged):
            waiting &= item.alive
            missing &= item.alive
            if not waiting and not got:
                raise InteractionFailed(ctx.protocol, ctx.instance, f"{', '.join(sorted(senders))} left")
    return got


async def receive_one(ctx: InteractionContext[Any], kind: type[M], sender: str, *, valid: Check[M] | None = None) -> M:
    """The ``kind`` message from ``sender`` (InteractionFailed if it dies first; see receive_from)."""
    return (await receive_from(ctx, kind, {sender}, valid=valid))[sender]


def most_votes(order: Sequence[str], choices: Iterable[str]) -> str:
    """The option of ``order`` chosen most often in ``choices``, ties to the earlier one in
    ``order`` (ValueError when ``order`` is empty): the tally of SF8 and S1."""
    tally: dict[str, int] = {}
    for c in choices:
        tally[c] = tally.get(c, 0) + 1
    best, most = "", -1
    for c in order:
        n = tally.get(c, 0)
        if n > most:
            best, most = c, n
    if most < 0:
        raise ValueError("no option to tally")
    return best


def offer_problem(candidates: Sequence[str], nexts: Sequence[str]) -> str:
    """Why a caller's candidates cannot be voted on ("" when they can): none, or not next behaviors."""
    if not candidates:
        return "no candidates"
    return "" if set(candidates) <= set(nexts) else "candidates not next behaviors"


def one_of(options: Sequence[str], what: str) -> Callable[[str], str]:
    """A check that a value is one of ``options`` (the reason when it is not)."""

    def check(value: str) -> str:
        return "" if value in options else f"{what} not one of the options"

    return check


async def exchange(ctx: InteractionContext[Any], mine: M, kind: type[M]) -> dict[str, M]:
    """Send ``mine`` to the subteam and collect one ``kind`` message from every live member (self too)."""
    await ctx.channel.send(mine)
    got = await receive_from(ctx, kind, set(ctx.members))
    if ctx.me not in got:  # our own message comes back through the bus; keep ours if it has not yet
        got[ctx.me] = mine
    return got


def roles(
    root: str,
    lead: str,
    lead_steps: Sequence[str],
    rest: str,
    rest_steps: Sequence[str],
    *,
    allocate: str = "SF2",
) -> list[Behavior]:
    """The nodes of a protocol with one leading role: ``root`` allocates one member to ``lead``.

    The graph is ``root ──allocate── lead (1 robot): lead_steps... | rest: rest_steps...``; each
    list of steps runs as a chain. Who leads is decided by the interaction ``allocate`` (SF2 by
    default, robot ids) bound on ``root``: a recursive social interaction. Bind a step class to
    each name of ``lead_steps`` and ``rest_steps``; in a step, :func:`role_holder` says who got
    ``lead``. Pass the nodes to ``BehaviorGraph(nodes, root)``.
    """
    if not lead_steps or not rest_steps:
        raise ProtocolError(f"roles({root!r}, ...) needs at least one step for {lead!r} and for {rest!r}", node=root)
    return [
        node(root, children=(lead, rest), points={"allocate": allocate}),
        node(lead, children=(lead_steps[0],), members=1),
        node(rest, children=(rest_steps[0],)),
        *chain(*lead_steps),
        *chain(*rest_steps),
    ]


def role_holder(ctx: InteractionContext[Any], role: str) -> str:
    """The member allocated to node ``role`` of this interaction's own graph (the lowest id if several).

    Raises InteractionFailed (so the protocol's fallback runs) when nobody holds the role, for
    instance because the allocation gave it to a member that has since left.
    """
    if ctx.team is None:
        raise InteractionFailed(ctx.protocol, ctx.instance, f"no roles are allocated yet (asked for {role})")
    who = sorted(ctx.team.who(role))
    if not who:
        raise InteractionFailed(ctx.protocol, ctx.instance, f"nobody was allocated to {role}")
    return who[0]


def ordered_assignment(order: Sequence[str], children: Sequence[Behavior]) -> dict[str, str]:
    """SF2's filling rule applied to robots in ``order`` (instead of id order)."""
    from ..kernel import allocate_by_ids

    rank = {r: f"{i:06d}" for i, r in enumerate(order)}
    by_rank = allocate_by_ids(rank.values(), children)
    back = {v: k for k, v in rank.items()}
    return {back[k]: c for k, c in by_rank.items()}


@dataclass
class Shared(Generic[M]):
    """The state of an :func:`allocate_by_exchange` protocol: every member's value, by sender."""

    got: dict[str, M] = field(default_factory=dict)


def allocate_by_exchange(
    name: str,
    message: type[M],
    mine: Callable[[InteractionContext[Shared[M]]], M],
    order: Callable[[dict[str, M]], list[str]],
    doc: str,
) -> Interaction[Shared[M]]:
    """An allocation that exchanges one value per member, then orders robots by it (SF3, SF6).

    Graph ``share → assign``: every member sends ``mine(ctx)`` and collects everyone's; all order
    the robots with ``order`` and fill the children as SF2 does. Falls back to SF2's rule by id.
    """
    from ..kernel import AllocateResult, allocate_by_ids

    class Share(Step[Shared[M]]):
        async def run(self) -> None:
            self.state.got = await exchange(self.ctx, mine(self.ctx), message)

    class Assign(Step[Shared[M]]):
        async def run(self) -> None:
            ctx = self.ctx
            ctx.result = AllocateResult(ordered_assignment(order(self.state.got), ctx.children))

    def fallback(ctx: InteractionContext[Shared[M]]) -> Result | None:
        return AllocateResult(allocate_by_ids(ctx.members, ctx.children))

    graph = BehaviorGraph(chain("share", "assign"), "share")
    return Interaction(
        name,
        "allocate",
        graph,
        {"share": Share, "assign": Assign},
        Shared[M],
        timeout=5.0,
        fallback=fallback,
        doc=doc,
    )
