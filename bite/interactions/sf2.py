"""SF2, allocate by robot ids: no messages.

Rule: robots in id order take the children in declared order, one each; robots left over go
round-robin to children with room (a child's ``members`` caps it). Members compute it alone.

- Messages and rounds: none.
- Agreement: holds when members agree on who is alive (liveliness; a robot joining or dying at
  the very moment of the point can split views for one lease at most).
- Validity: every member gets at most one child; children are covered in order while robots last.
- Termination: immediate. Partition: both sides allocate among themselves and progress.
- Timeout: 1 s (never reached). Fallback: none needed.
"""

from __future__ import annotations

from ..kernel import AllocateResult, Step, allocate_by_ids
from .base import single_step


class Assign(Step):
    """Assign children by id."""

    async def run(self) -> None:
        self.ctx.result = AllocateResult(allocate_by_ids(self.ctx.members, self.ctx.children))


INTERACTION = single_step("SF2", "allocate", Assign, talks=False, timeout=1.0, doc=__doc__ or "")
