"""SF6, allocate by color: members exchange their color attribute, then assign alike.

Graph: ``share → assign``. Each member sends its ``color`` (the spec's robot attribute); robots in
the order of their colors' names (ties by id) take the children as SF2 fills them.

- Messages: N. Rounds: 1. Validity: as SF2.
- Agreement: all order the same exchanged values while every member stays alive. A member
  that sends its value and then dies may be counted by some survivors and not others (one
  round, no announcement), so under a crash only termination is promised; S2 or a called
  protocol closes the gap.
- Termination: dead members drop out; bounded by the 5 s timeout. Partition: both sides allocate
  among themselves. Fallback: SF2's rule by id.
"""

from __future__ import annotations

from ..bus.messages import Message
from ..kernel import InteractionContext
from .base import Shared, allocate_by_exchange


class Color(Message, frozen=True, kw_only=True, tag="sf6.color"):
    """A member's color."""

    color: str


def _mine(ctx: InteractionContext[Shared[Color]]) -> Color:
    return Color(sender=ctx.me, color=str(ctx.attributes.get(ctx.me, {}).get("color", "")))


def _order(got: dict[str, Color]) -> list[str]:
    return sorted(got, key=lambda r: (got[r].color, r))


INTERACTION = allocate_by_exchange("SF6", Color, _mine, _order, __doc__ or "")
