"""Helpers to write interaction behaviors as behavior graphs of steps."""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import Any

from ..bus.messages import Message
from ..kernel import (
    Behavior,
    BehaviorGraph,
    InteractionContext,
    InteractionFailed,
    MembersChanged,
    Point,
    PointKind,
    Step,
)
from ..kernel.interaction import Interaction, Result

__all__ = [
    "allocate_by_exchange",
    "chain",
    "exchange",
    "node",
    "ordered_assignment",
    "receive_from",
    "role_holder",
    "roles",
    "single_step",
]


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
    step: type[Step],
    *,
    talks: bool,
    doc: str,
    timeout: float = 5.0,
    fallback: Callable[[InteractionContext], Result | None] | None = None,
) -> Interaction:
    """An interaction whose graph is one atomic step."""
    graph = BehaviorGraph([node("rule")], "rule")
    return Interaction(name, kind, graph, {"rule": step}, timeout=timeout, talks=talks, fallback=fallback, doc=doc)


async def receive_from(ctx: InteractionContext, kind: type[Message], senders: set[str]) -> dict[str, Message]:
    """Collect one ``kind`` message from each of ``senders`` still alive.

    The wait set shrinks when members leave (liveliness), so this ends when every live sender has
    spoken; the interaction's timeout bounds it otherwise. Raises InteractionFailed if every
    sender is gone before anything arrived from them.
    """
    got: dict[str, Message] = {}
    waiting = set(senders) & ctx.channel.alive()
    if senders and not waiting:
        raise InteractionFailed(ctx.protocol, ctx.instance, f"{', '.join(sorted(senders))} not alive")
    while waiting - got.keys():
        item = await ctx.channel.receive()
        if isinstance(item, MembersChanged):
            waiting &= item.alive
            if not waiting and not got:
                raise InteractionFailed(ctx.protocol, ctx.instance, f"{', '.join(sorted(senders))} left")
            continue
        if isinstance(item, kind) and item.sender in senders and item.sender not in got:
            got[item.sender] = item
    return got


async def receive_one(ctx: InteractionContext, kind: type[Message], sender: str) -> Any:
    """The ``kind`` message from ``sender`` (InteractionFailed if it dies first; see receive_from)."""
    return (await receive_from(ctx, kind, {sender}))[sender]


async def exchange(ctx: InteractionContext, mine: Message, kind: type[Message]) -> dict[str, Message]:
    """Send ``mine`` to the subteam and collect one ``kind`` message from every live member (self too)."""
    await ctx.channel.send(mine)
    got = await receive_from(ctx, kind, set(ctx.members))
    if ctx.me not in got:  # our own message comes back through the bus; keep ours if it has not yet
        got[ctx.me] = mine
    return got


def roles(root: str, lead: str, lead_steps: Sequence[str], rest: str, rest_steps: Sequence[str]) -> list[Behavior]:
    """A graph whose first step allocates one member to ``lead`` and the others to ``rest``, through SF2.

    This is how protocols here coordinate their own steps through another interaction (recursive
    social interaction): who leads is itself decided by an allocation bound to SF2.
    """
    return [
        node(root, children=(lead, rest), points={"allocate": "SF2"}),
        node(lead, children=(lead_steps[0],), members=1),
        node(rest, children=(rest_steps[0],)),
        *chain(*lead_steps),
        *chain(*rest_steps),
    ]


def role_holder(ctx: InteractionContext, role: str) -> str:
    """The member allocated to ``role`` in this interaction's own graph."""
    assert ctx.team is not None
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


def allocate_by_exchange(
    name: str,
    message: type[Message],
    mine: Callable[[InteractionContext], Message],
    order: Callable[[dict[str, Message]], list[str]],
    doc: str,
) -> Interaction:
    """An allocation that exchanges one value per member, then orders robots by it (SF3, SF6).

    Graph ``share → assign``: every member sends ``mine(ctx)`` and collects everyone's; all order
    the robots with ``order`` and fill the children as SF2 does. Falls back to SF2's rule by id.
    """
    from ..kernel import AllocateResult, allocate_by_ids

    class Share(Step):
        async def run(self) -> None:
            self.ctx.blackboard["shared"] = await exchange(self.ctx, mine(self.ctx), message)

    class Assign(Step):
        async def run(self) -> None:
            ctx = self.ctx
            ctx.result = AllocateResult(ordered_assignment(order(ctx.blackboard["shared"]), ctx.children))

    def fallback(ctx: InteractionContext) -> Result | None:
        return AllocateResult(allocate_by_ids(ctx.members, ctx.children))

    graph = BehaviorGraph(chain("share", "assign"), "share")
    return Interaction(
        name, "allocate", graph, {"share": Share, "assign": Assign}, timeout=5.0, fallback=fallback, doc=doc
    )
