"""SF3, allocate by head angle: members exchange their head's pan angle, then assign alike.

Graph: ``share → assign``. Each member sends its current head pan (the world-model fact
``head_pan``, radians; 0 if the spec does not declare it); robots ordered from the most
leftward-looking to the most rightward (ties by id) take the children as SF2 fills them.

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


class HeadAngle(Message, frozen=True, kw_only=True, tag="sf3.head"):
    """A member's head pan angle (rad)."""

    pan: float


def _mine(ctx: InteractionContext[Shared[HeadAngle]]) -> HeadAngle:
    pan = ctx.facts.get("head_pan", 0.0)
    return HeadAngle(sender=ctx.me, pan=float(pan) if isinstance(pan, (int, float)) else 0.0)


def _order(got: dict[str, HeadAngle]) -> list[str]:
    return sorted(got, key=lambda r: (-got[r].pan, r))


INTERACTION = allocate_by_exchange("SF3", HeadAngle, _mine, _order, __doc__ or "")
