"""SF1, decide by robot ids: no messages.

Rule: the subteam takes the first enabled candidate in graph order, which is the choice the
lowest-id member would make; every member computes it alone from what it knows.

- Messages and rounds: none.
- Agreement: holds when members agree on which candidates are enabled (the world model informs
  them of the facts that enable a candidate, Algorithm 2); it cannot be checked without talking.
- Validity: the result is an enabled candidate. Termination: immediate. Partition: both sides
  progress alone (nothing to reconcile but the facts).
- Timeout: 1 s (never reached). Fallback: none needed.
"""

from __future__ import annotations

from ..kernel import DecideResult, Step, first_enabled
from .base import single_step


class Choose(Step):
    """Pick the first enabled candidate."""

    async def run(self) -> None:
        self.ctx.result = DecideResult(first_enabled(self.ctx.candidates))


INTERACTION = single_step("SF1", "decide", Choose, talks=False, timeout=1.0, doc=__doc__ or "")
