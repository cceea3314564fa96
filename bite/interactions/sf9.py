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

from dataclasses import dataclass, field

from ..bus.messages import Message
from ..kernel import BehaviorGraph, DecideResult, InteractionContext, Step, first_enabled
from ..kernel.interaction import Interaction, Result
from .base import offer_problem, one_of, receive_from, receive_one, role_holder, roles


class Call(Message, frozen=True, kw_only=True, tag="sf9.call"):
    """The caller opens the vote on these candidates."""

    candidates: list[str]


class Ranking(Message, frozen=True, kw_only=True, tag="sf9.ranking"):
    """A voter's ranked ballot."""

    ranking: list[str]


class Winner(Message, frozen=True, kw_only=True, tag="sf9.winner"):
    """The caller's announced winner, to be acknowledged."""

    winner: str


class Ack(Message, frozen=True, kw_only=True, tag="sf9.ack"):
    """A voter holds the announced winner."""

    winner: str


class Commit(Message, frozen=True, kw_only=True, tag="sf9.commit"):
    """Every live voter acknowledged: adopt the winner."""

    winner: str


@dataclass
class RankedVote:
    """What the steps of one ranked vote share."""

    offered: list[str] = field(default_factory=list)  # the candidates of the call
    rankings: dict[str, list[str]] = field(default_factory=dict)  # the caller's: member -> ranking
    winner: str = ""


def _rank(ctx: InteractionContext[RankedVote], offered: list[str]) -> list[str]:
    mine = [c for c in ctx.candidates if c in offered]
    return mine + [c for c in offered if c not in mine]


class CallVote(Step[RankedVote]):
    """Open the vote; the caller's own ranking is its enabled candidates."""

    async def run(self) -> None:
        ctx, vote = self.ctx, self.state
        vote.offered = list(ctx.candidates)
        vote.rankings = {ctx.me: list(ctx.candidates)}
        await ctx.channel.send(Call(sender=ctx.me, candidates=list(ctx.candidates)))


class Collect(Step[RankedVote]):
    """Wait for a ranking from every live voter."""

    async def run(self) -> None:
        ctx = self.ctx
        others = set(ctx.members) - {ctx.me}
        if others:
            for sender, msg in (await receive_from(ctx, Ranking, others)).items():
                self.state.rankings[sender] = msg.ranking


class Announce(Step[RankedVote]):
    """Borda count (ties to graph order), then announce the winner."""

    async def run(self) -> None:
        ctx, vote = self.ctx, self.state
        offered = vote.offered
        score = dict.fromkeys(offered, 0)
        for ranking in vote.rankings.values():
            for place, c in enumerate(r for r in ranking if r in score):
                score[c] += len(offered) - place
        vote.winner = max(offered, key=lambda c: (score[c], -offered.index(c)))
        await ctx.channel.send(Winner(sender=ctx.me, winner=vote.winner))


class Confirm(Step[RankedVote]):
    """Wait for every live voter's acknowledgement, then commit."""

    async def run(self) -> None:
        ctx = self.ctx
        others = set(ctx.members) - {ctx.me}
        if others:
            await receive_from(ctx, Ack, others)
        await ctx.channel.send(Commit(sender=ctx.me, winner=self.state.winner))
        ctx.result = DecideResult(self.state.winner)


class AwaitCall(Step[RankedVote]):
    """Wait for the caller's call."""

    async def run(self) -> None:
        nexts = self.ctx.behavior.next
        msg = await receive_one(
            self.ctx,
            Call,
            role_holder(self.ctx, "caller"),
            valid=lambda m: offer_problem(m.candidates, nexts),
        )
        self.state.offered = list(msg.candidates)


class Rank(Step[RankedVote]):
    """Send this voter's ranking."""

    async def run(self) -> None:
        ctx = self.ctx
        ranking = Ranking(sender=ctx.me, ranking=_rank(ctx, self.state.offered))
        await ctx.channel.send_to(role_holder(ctx, "caller"), ranking)  # to the caller alone


class AwaitWinner(Step[RankedVote]):
    """Wait for the announced winner."""

    async def run(self) -> None:
        check = one_of(self.state.offered, "winner")
        msg = await receive_one(self.ctx, Winner, role_holder(self.ctx, "caller"), valid=lambda m: check(m.winner))
        self.state.winner = msg.winner


class Acknowledge(Step[RankedVote]):
    """Acknowledge the winner this voter holds."""

    async def run(self) -> None:
        ack = Ack(sender=self.ctx.me, winner=self.state.winner)
        await self.ctx.channel.send_to(role_holder(self.ctx, "caller"), ack)  # to the caller alone


class AwaitCommit(Step[RankedVote]):
    """Adopt the winner on the caller's commit."""

    async def run(self) -> None:
        check = one_of([self.state.winner], "commit")
        msg = await receive_one(self.ctx, Commit, role_holder(self.ctx, "caller"), valid=lambda m: check(m.winner))
        self.ctx.result = DecideResult(msg.winner)


def _fallback(ctx: InteractionContext[RankedVote]) -> Result | None:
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
    RankedVote,
    timeout=5.0,
    fallback=_fallback,
    doc=__doc__ or "",
)
