"""S3, synchronized termination: wait until every member has finished its chain.

Graph: ``announce_done → wait_all``. Each member, on reaching the end of the behavior, tells the
subteam it is done and waits until every live member has said the same; then all go on together.

- Messages: N (one ``done`` each). Rounds: 1.
- Agreement: nobody goes on until every live member is done (or the timeout). Validity: returns
  no new child (the chain goes on as the graph says).
- Termination: members that die are dropped from the wait set (liveliness); a slow member holds
  the others up to the timeout, 30 s by default since members may finish their chains far apart.
- Partition: both sides progress after the timeout (no quorum).
- Fallback (timeout): go on without the missing members.
"""

from __future__ import annotations

from ..bus.messages import Message
from ..kernel import BehaviorGraph, InteractionContext, Step, TerminateResult
from ..kernel.interaction import Interaction, Result
from .base import chain, receive_from


class Done(Message, frozen=True, kw_only=True, tag="s3.done"):
    """The sender has finished its chain."""


class AnnounceDone(Step):
    """Tell the subteam this member is done."""

    async def run(self) -> None:
        await self.ctx.channel.send(Done(sender=self.ctx.me))


class WaitAll(Step):
    """Wait for every live member's ``done`` (this member's own included)."""

    async def run(self) -> None:
        ctx = self.ctx
        await receive_from(ctx, Done, set(ctx.members))
        ctx.result = TerminateResult(None)


def _fallback(ctx: InteractionContext) -> Result | None:
    return TerminateResult(None)


INTERACTION = Interaction(
    "S3",
    "terminate",
    BehaviorGraph(chain("announce_done", "wait_all"), "announce_done"),
    {"announce_done": AnnounceDone, "wait_all": WaitAll},
    timeout=30.0,
    talks=True,
    fallback=_fallback,
    doc=__doc__ or "",
)
