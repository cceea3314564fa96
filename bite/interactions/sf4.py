"""SF4, the formation leader decides by how often the behavior ran, and tells all.

Graph (recursive: the leader is allocated through SF2)::

    sf4 ──allocate (SF2)──┬── leader (1 robot): choose → tell
                          └── member:           await_decision

- Rule: the leader's enabled candidates in graph order, indexed by how often the point's
  behavior has run on the leader (as SF7, but one robot's count binds all).
- Messages: 1. Rounds: 1. Agreement: everyone adopts the leader's choice. Validity: the leader's
  enabled candidate.
- Termination: a member whose leader dies fails over at once; bounded by the 5 s timeout.
- Partition: the side without the leader falls back (both sides progress).
- Fallback: the local SF7 rule.
"""

from __future__ import annotations

from ..bus.messages import Message, register
from ..kernel import BehaviorGraph, DecideResult, InteractionContext, Step
from ..kernel.interaction import Interaction, Result
from .base import receive_one, role_holder, roles


class Decision(Message, frozen=True, kw_only=True, tag="sf4.decision"):
    """The leader's choice."""

    choice: str


register(Decision)


def _by_runs(ctx: InteractionContext) -> str:
    n = max(0, ctx.runs.get(ctx.behavior.name, 1) - 1)
    return ctx.candidates[n % len(ctx.candidates)]


class Choose(Step):
    """The leader picks."""

    async def run(self) -> None:
        self.ctx.blackboard["choice"] = _by_runs(self.ctx)


class Tell(Step):
    """The leader tells all."""

    async def run(self) -> None:
        ctx = self.ctx
        await ctx.channel.send(Decision(sender=ctx.me, choice=ctx.blackboard["choice"]))
        ctx.result = DecideResult(ctx.blackboard["choice"])


class AwaitDecision(Step):
    """Members adopt the leader's choice."""

    async def run(self) -> None:
        ctx = self.ctx
        leader = role_holder(ctx, "leader")
        msg = await receive_one(ctx, Decision, leader)
        ctx.result = DecideResult(msg.choice)


def _fallback(ctx: InteractionContext) -> Result | None:
    return DecideResult(_by_runs(ctx)) if ctx.candidates else None


INTERACTION = Interaction(
    "SF4",
    "decide",
    BehaviorGraph(roles("sf4", "leader", ["choose", "tell"], "member", ["await_decision"]), "sf4"),
    {"choose": Choose, "tell": Tell, "await_decision": AwaitDecision},
    timeout=5.0,
    fallback=_fallback,
    doc=__doc__ or "",
)
