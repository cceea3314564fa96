"""SF7, decide by how often the behavior ran: local counters, no messages.

Rule: the enabled candidates in graph order, indexed by how many times this point's behavior has
run on this robot (modulo their number). Members that ran the same history count the same.

- Messages and rounds: none. Agreement: as long as members share the history (they do when they
  took the same decisions) and see the same enabled candidates. Validity: an enabled candidate.
- Termination: immediate. Partition: both sides progress. Timeout 1 s (never reached).
"""

from __future__ import annotations

from ..kernel import DecideResult, Step
from .base import single_step


class ByRuns(Step):
    """Pick by the run counter."""

    async def run(self) -> None:
        ctx = self.ctx
        n = max(0, ctx.runs.get(ctx.behavior.name, 1) - 1)
        ctx.result = DecideResult(ctx.candidates[n % len(ctx.candidates)])


INTERACTION = single_step("SF7", "decide", ByRuns, talks=False, timeout=1.0, doc=__doc__ or "")
