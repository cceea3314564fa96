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

from dataclasses import dataclass

from ..bus.messages import Message
from ..kernel import BehaviorGraph, DecideResult, InteractionContext, Step
from ..kernel.interaction import Interaction, Result
from .base import one_of, receive_one, role_holder, roles


class Decision(Message, frozen=True, kw_only=True, tag="sf4.decision"):
    """The leader's choice."""

    choice: str


@dataclass
class Lead:
    """What the leader's steps share."""

    choice: str = ""


def _by_runs(ctx: InteractionContext[Lead]) -> str:
    n = max(0, ctx.runs.get(ctx.behavior.name, 1) - 1)
    return ctx.candidates[n % len(ctx.candidates)]


class Choose(Step[Lead]):
    """The leader picks."""

    async def run(self) -> None:
        self.state.choice = _by_runs(self.ctx)


class Tell(Step[Lead]):
    """The leader tells all."""

    async def run(self) -> None:
        ctx, choice = self.ctx, self.state.choice
        await ctx.channel.send(Decision(sender=ctx.me, choice=choice))
        ctx.result = DecideResult(choice)


class AwaitDecision(Step[Lead]):
    """Members adopt the leader's choice."""

    async def run(self) -> None:
        check = one_of(self.ctx.behavior.next, "choice")
        msg = await receive_one(self.ctx, Decision, role_holder(self.ctx, "leader"), valid=lambda m: check(m.choice))
        self.ctx.result = DecideResult(msg.choice)


def _fallback(ctx: InteractionContext[Lead]) -> Result | None:
    return DecideResult(_by_runs(ctx)) if ctx.candidates else None


INTERACTION = Interaction(
    "SF4",
    "decide",
    BehaviorGraph(roles("sf4", "leader", ["choose", "tell"], "member", ["await_decision"]), "sf4"),
    {"choose": Choose, "tell": Tell, "await_decision": AwaitDecision},
    Lead,
    timeout=5.0,
    fallback=_fallback,
    doc=__doc__ or "",
)
