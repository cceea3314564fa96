"""SF9, complex voting: ranked ballots, a Borda count, acknowledgements and a commit.

Graph (recursive: the caller is allocated through SF2)::

    sf9 ──allocate (SF2)──┬── caller: call → collect → announce → confirm
                          └── voter:  await_call → rank → await_result → ack → await_commit

Voters rank every candidate (their enabled ones first, in graph order); the caller scores them
with a Borda count (ties to graph order), announces the winner, waits until every live member
acknowledges it, then commits; members adopt the winner only on the commit.

- Messages: 1 call + (N-1) ballots + 1 result + (N-1) acks + 1 commit = 2N+1. Rounds: 5.
- Agreement: nobody commits before every live member holds the same winner. Validity: a
  candidate the caller offered.
- Termination: dead voters drop out of both waits; a voter whose caller dies fails over at once;
  bounded by the 5 s timeout. Partition: the side without the caller falls back.
- Fallback: the local SF1 rule.
"""

from __future__ import annotations

from ..bus.messages import Message, register
from ..kernel import BehaviorGraph, DecideResult, InteractionContext, Step, first_enabled
from ..kernel.interaction import Interaction, Result
from .base import receive_from, receive_one, role_holder, roles


class Call(Message, frozen=True, kw_only=True, tag="sf9.call"):
    candidates: list[str]


class Ranking(Message, frozen=True, kw_only=True, tag="sf9.ranking"):
    ranking: list[str]


class Winner(Message, frozen=True, kw_only=True, tag="sf9.winner"):
    winner: str


class Ack(Message, frozen=True, kw_only=True, tag="sf9.ack"):
    winner: str


class Commit(Message, frozen=True, kw_only=True, tag="sf9.commit"):
    winner: str


register(Call, Ranking, Winner, Ack, Commit)


def _rank(ctx: InteractionContext, offered: list[str]) -> list[str]:
    mine = [c for c in ctx.candidates if c in offered]
    return mine + [c for c in offered if c not in mine]


class CallVote(Step):
    async def run(self) -> None:
        ctx = self.ctx
        ctx.blackboard["offered"] = list(ctx.candidates)
        ctx.blackboard["rankings"] = {ctx.me: list(ctx.candidates)}
        await ctx.channel.send(Call(sender=ctx.me, candidates=list(ctx.candidates)))


class Collect(Step):
    async def run(self) -> None:
        ctx = self.ctx
        others = set(ctx.members) - {ctx.me}
        if others:
            for sender, msg in (await receive_from(ctx, Ranking, others)).items():
                assert isinstance(msg, Ranking)
                ctx.blackboard["rankings"][sender] = msg.ranking


class Announce(Step):
    async def run(self) -> None:
        ctx = self.ctx
        offered: list[str] = ctx.blackboard["offered"]
        score = dict.fromkeys(offered, 0)
        for ranking in ctx.blackboard["rankings"].values():
            for place, c in enumerate(r for r in ranking if r in score):
                score[c] += len(offered) - place
        winner = max(offered, key=lambda c: (score[c], -offered.index(c)))
        ctx.blackboard["winner"] = winner
        await ctx.channel.send(Winner(sender=ctx.me, winner=winner))


class Confirm(Step):
    async def run(self) -> None:
        ctx = self.ctx
        others = set(ctx.members) - {ctx.me}
        if others:
            await receive_from(ctx, Ack, others)
        await ctx.channel.send(Commit(sender=ctx.me, winner=ctx.blackboard["winner"]))
        ctx.result = DecideResult(ctx.blackboard["winner"])


class AwaitCall(Step):
    async def run(self) -> None:
        ctx = self.ctx
        caller = role_holder(ctx, "caller")
        msg = await receive_one(ctx, Call, caller)
        ctx.blackboard["offered"] = list(msg.candidates)


class Rank(Step):
    async def run(self) -> None:
        ctx = self.ctx
        await ctx.channel.send(Ranking(sender=ctx.me, ranking=_rank(ctx, ctx.blackboard["offered"])))


class AwaitWinner(Step):
    async def run(self) -> None:
        ctx = self.ctx
        caller = role_holder(ctx, "caller")
        msg = await receive_one(ctx, Winner, caller)
        ctx.blackboard["winner"] = msg.winner


class Acknowledge(Step):
    async def run(self) -> None:
        await self.ctx.channel.send(Ack(sender=self.ctx.me, winner=self.ctx.blackboard["winner"]))


class AwaitCommit(Step):
    async def run(self) -> None:
        ctx = self.ctx
        caller = role_holder(ctx, "caller")
        msg = await receive_one(ctx, Commit, caller)
        ctx.result = DecideResult(msg.winner)


def _fallback(ctx: InteractionContext) -> Result | None:
    return DecideResult(first_enabled(ctx.candidates)) if ctx.candidates else None


INTERACTION = Interaction(
    "SF9",
    "decide",
    BehaviorGraph(
        roles(
            "sf9",
            "caller",
            ["call", "collect", "announce", "confirm"],
            "voter",
            ["await_call", "rank", "await_result", "ack", "await_commit"],
        ),
        "sf9",
    ),
    {
        "call": CallVote,
        "collect": Collect,
        "announce": Announce,
        "confirm": Confirm,
        "await_call": AwaitCall,
        "rank": Rank,
        "await_result": AwaitWinner,
        "ack": Acknowledge,
        "await_commit": AwaitCommit,
    },
    timeout=5.0,
    fallback=_fallback,
    doc=__doc__ or "",
)
