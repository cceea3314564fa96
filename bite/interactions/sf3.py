"""SF3, allocate by head angle: members exchange their head's pan angle, then assign alike.

Graph: ``share → assign``. Each member sends its current head pan (the world-model fact
``head_pan``, radians; 0 if the spec does not declare it); robots ordered from the most
leftward-looking to the most rightward (ties by id) take the children as SF2 fills them.

- Messages: N. Rounds: 1. Agreement: all order the same exchanged angles. Validity: as SF2.
- Termination: dead members drop out; bounded by the 5 s timeout. Partition: both sides allocate
  among themselves. Fallback: SF2's rule by id.
"""

from __future__ import annotations

from ..bus.messages import Message, register
from ..kernel import AllocateResult, BehaviorGraph, InteractionContext, Step, allocate_by_ids
from ..kernel.interaction import Interaction, Result
from .base import chain, exchange, ordered_assignment


class HeadAngle(Message, frozen=True, kw_only=True, tag="sf3.head"):
    """A member's head pan angle (rad)."""

    pan: float


register(HeadAngle)


class Share(Step):
    async def run(self) -> None:
        ctx = self.ctx
        pan = ctx.facts.get("head_pan", 0.0)
        mine = HeadAngle(sender=ctx.me, pan=float(pan) if isinstance(pan, (int, float)) else 0.0)
        ctx.blackboard["angles"] = await exchange(ctx, mine, HeadAngle)


class Assign(Step):
    async def run(self) -> None:
        ctx = self.ctx
        got = ctx.blackboard["angles"]
        order = sorted(got, key=lambda r: (-got[r].pan, r))
        ctx.result = AllocateResult(ordered_assignment(order, ctx.children))


def _fallback(ctx: InteractionContext) -> Result | None:
    return AllocateResult(allocate_by_ids(ctx.members, ctx.children))


INTERACTION = Interaction(
    "SF3",
    "allocate",
    BehaviorGraph(chain("share", "assign"), "share"),
    {"share": Share, "assign": Assign},
    timeout=5.0,
    fallback=_fallback,
    doc=__doc__ or "",
)
