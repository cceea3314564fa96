"""S1, a called vote: one member calls the vote, every member votes, the caller announces the winner.

The voting behavior of the paper's Fig. 1-c.

Its graph (a recursive social interaction: who calls is an allocation bound to SF2)::

    vote ──allocate (SF2)──┬── caller (1 robot):  call → collect → announce
                           └── voter:             await_call → cast → await_result

- Messages: 1 call + (N-1) ballots + 1 result = N+1 for N members (the caller's own ballot is
  not sent); ballots go to the caller's inbox, so a decision costs 3N-1 receptions. Rounds: 3.
- Ballot: each voter votes for its first enabled candidate that the call lists (else the call's
  first). Tally: most votes; ties go to the earlier candidate in graph order.
- Agreement: every member that commits takes the caller's announced winner. Validity: the winner
  is one of the caller's enabled candidates.
- Termination: the caller waits only for live members (liveliness shrinks the wait set); a voter
  whose caller dies fails at once. Either way the 5 s timeout bounds it.
- Partition: no quorum; the side without the caller fails over to the fallback, so both sides
  progress and reconcile only through later decisions.
- Fallback (timeout, caller lost): the local SF1 rule, first enabled candidate.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from ..bus.messages import Message
from ..kernel import BehaviorGraph, DecideResult, InteractionContext, Step, first_enabled
from ..kernel.interaction import Interaction, Result
from .base import most_votes, offer_problem, one_of, receive_from, receive_one, role_holder, roles


class VoteCall(Message, frozen=True, kw_only=True, tag="s1.call"):
    """The caller opens the vote on these candidates."""

    candidates: list[str]


class Ballot(Message, frozen=True, kw_only=True, tag="s1.ballot"):
    """One member's vote."""

    choice: str


class VoteResult(Message, frozen=True, kw_only=True, tag="s1.result"):
    """The caller's announcement."""

    winner: str


@dataclass
class Vote:
    """What the steps of one vote share."""

    offered: list[str] = field(default_factory=list)  # the candidates of the call
    ballots: dict[str, str] = field(default_factory=dict)  # the caller's count: member -> choice


def _preference(ctx: InteractionContext[Vote], offered: list[str]) -> str:
    for c in ctx.candidates:
        if c in offered:
            return c
    return offered[0]


class Call(Step[Vote]):
    """Send the call, and count the caller's own ballot."""

    async def run(self) -> None:
        ctx, vote = self.ctx, self.state
        vote.offered = list(ctx.candidates)
        vote.ballots = {ctx.me: ctx.candidates[0]}
        await ctx.channel.send(VoteCall(sender=ctx.me, candidates=list(ctx.candidates)))


class Collect(Step[Vote]):
    """Wait for a ballot from every live member."""

    async def run(self) -> None:
        ctx, vote = self.ctx, self.state
        others = set(ctx.members) - {ctx.me}
        check = one_of(vote.offered, "ballot")
        got = await receive_from(ctx, Ballot, others, valid=lambda m: check(m.choice)) if others else {}
        for sender, msg in got.items():
            vote.ballots[sender] = msg.choice


class Announce(Step[Vote]):
    """Tally and announce."""

    async def run(self) -> None:
        ctx, vote = self.ctx, self.state
        winner = most_votes(vote.offered, vote.ballots.values())
        await ctx.channel.send(VoteResult(sender=ctx.me, winner=winner))
        ctx.result = DecideResult(winner)


class AwaitCall(Step[Vote]):
    """Wait for the caller's call."""

    async def run(self) -> None:
        nexts = self.ctx.behavior.next
        msg = await receive_one(
            self.ctx, VoteCall, role_holder(self.ctx, "caller"), valid=lambda m: offer_problem(m.candidates, nexts)
        )
        self.state.offered = list(msg.candidates)


class Cast(Step[Vote]):
    """Send this member's ballot."""

    async def run(self) -> None:
        ctx = self.ctx
        ballot = Ballot(sender=ctx.me, choice=_preference(ctx, self.state.offered))
        await ctx.channel.send_to(role_holder(ctx, "caller"), ballot)  # to the caller alone


class AwaitResult(Step[Vote]):
    """Wait for the announcement and adopt it."""

    async def run(self) -> None:
        check = one_of(self.state.offered, "winner")
        msg = await receive_one(self.ctx, VoteResult, role_holder(self.ctx, "caller"), valid=lambda m: check(m.winner))
        self.ctx.result = DecideResult(msg.winner)


def _fallback(ctx: InteractionContext[Vote]) -> Result | None:
    return DecideResult(first_enabled(ctx.candidates)) if ctx.candidates else None


GRAPH = BehaviorGraph(
    roles("vote", "caller", ["call", "collect", "announce"], "voter", ["await_call", "cast", "await_result"]),
    "vote",
)

INTERACTION = Interaction(
    "S1",
    "decide",
    GRAPH,
    {
        "call": Call,
        "collect": Collect,
        "announce": Announce,
        "await_call": AwaitCall,
        "cast": Cast,
        "await_result": AwaitResult,
    },
    Vote,
    timeout=5.0,
    talks=True,
    fallback=_fallback,
    doc=__doc__ or "",
)
