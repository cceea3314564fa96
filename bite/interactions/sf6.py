"""SF6, allocate by color: members exchange their color attribute, then assign alike.

Graph: ``share → assign``. Each member sends its ``color`` (the spec's robot attribute); robots in
the order of their colors' names (ties by id) take the children as SF2 fills them.

- Messages: N. Rounds: 1. Agreement: all order the same exchanged colors. Validity: as SF2.
- Termination: dead members drop out; bounded by the 5 s timeout. Partition: both sides allocate
  among themselves. Fallback: SF2's rule by id.
"""

from __future__ import annotations

from ..bus.messages import Message, register
from ..kernel import AllocateResult, BehaviorGraph, InteractionContext, Step, allocate_by_ids
from ..kernel.interaction import Interaction, Result
from .base import chain, exchange, ordered_assignment


class Color(Message, frozen=True, kw_only=True, tag="sf6.color"):
    """A member's color."""

    color: str


register(Color)


class Share(Step):
    async def run(self) -> None:
        ctx = self.ctx
        color = str(ctx.attributes.get(ctx.me, {}).get("color", ""))
        ctx.blackboard["colors"] = await exchange(ctx, Color(sender=ctx.me, color=color), Color)


class Assign(Step):
    async def run(self) -> None:
        ctx = self.ctx
        got = ctx.blackboard["colors"]
        order = sorted(got, key=lambda r: (got[r].color, r))
        ctx.result = AllocateResult(ordered_assignment(order, ctx.children))


def _fallback(ctx: InteractionContext) -> Result | None:
    return AllocateResult(allocate_by_ids(ctx.members, ctx.children))


INTERACTION = Interaction(
    "SF6",
    "allocate",
    BehaviorGraph(chain("share", "assign"), "share"),
    {"share": Share, "assign": Assign},
    timeout=5.0,
    fallback=_fallback,
    doc=__doc__ or "",
)
