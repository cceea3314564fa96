"""SF8, voting: every member casts a ballot to all, every member tallies the same ballots.

Graph: ``cast → tally``. No caller: each member votes for its first enabled candidate and waits
for a ballot from every live member, then all apply the same tally (most votes; ties to the
earlier candidate in graph order), so all commit the same winner without an announcement.

- Messages: N (one ballot each). Rounds: 1.
- Agreement: holds when every member counts the same ballots: members that die before voting are
  dropped from everyone's wait set (liveliness), but a member that votes and then dies may be
  counted by some and not others only if its ballot is lost in flight (reliable delivery makes
  that rare; S1 or SF9 close the gap with an announcement or acknowledgements).
- Validity: the winner is a candidate some member found enabled.
- Termination: bounded by the 5 s timeout; a slow member holds the others until then.
- Partition: both sides tally what they hear and progress (no quorum).
- Fallback (timeout): the local SF1 rule.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from ..bus.messages import Message
from ..kernel import BehaviorGraph, DecideResult, InteractionContext, Step, first_enabled
from ..kernel.interaction import Interaction, Result
from .base import chain, exchange, most_votes


class Vote(Message, frozen=True, kw_only=True, tag="sf8.vote"):
    """One member's ballot, with the candidates it saw enabled."""

    choice: str
    candidates: list[str]


@dataclass
class Ballots:
    """Every member's ballot, by sender."""

    got: dict[str, Vote] = field(default_factory=dict)


class Cast(Step[Ballots]):
    """Vote for this member's first enabled candidate; collect everyone's ballots."""

    async def run(self) -> None:
        ctx = self.ctx
        mine = Vote(sender=ctx.me, choice=ctx.candidates[0], candidates=list(ctx.candidates))
        self.state.got = await exchange(ctx, mine, Vote)


class Tally(Step[Ballots]):
    """The same count at every member."""

    async def run(self) -> None:
        ctx = self.ctx
        ballots = self.state.got
        seen: set[str] = set()  # every candidate some member found enabled
        for b in ballots.values():
            seen.update(b.candidates)
        graph_order = [c for c in ctx.behavior.next if c in seen]
        winner = most_votes(graph_order, (b.choice for b in ballots.values()))
        ctx.result = DecideResult(winner)


def _fallback(ctx: InteractionContext[Ballots]) -> Result | None:
    return DecideResult(first_enabled(ctx.candidates)) if ctx.candidates else None


INTERACTION = Interaction(
    "SF8",
    "decide",
    BehaviorGraph(chain("cast", "tally"), "cast"),
    {"cast": Cast, "tally": Tally},
    Ballots,
    timeout=5.0,
    fallback=_fallback,
    doc=__doc__ or "",
)
