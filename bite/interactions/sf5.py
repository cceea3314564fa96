"""SF5, members elect a leader; the leader picks the next behavior at random and tells all.

Graph: ``stand → elect → pick → announce`` (every member runs it; only the elected leader's pick
and announcement count). Each member stands with a number drawn from a generator seeded by the
decision instance and its id; the highest number leads (ties to the lower id); the leader picks
uniformly among its enabled candidates, with a generator seeded by the instance.

- Messages: N candidacies + 1 announcement. Rounds: 2.
- Agreement: every member elects the same leader from the same candidacies, then adopts its
  announcement. A member that stands and then dies may be counted by some and not others, so
  under a crash two leaders can be elected; only termination is promised then. Validity: the
  leader's enabled candidate.
- Termination: dead members drop out of the election; a member whose leader dies fails over at
  once; bounded by the 5 s timeout. Partition: each side elects its own leader and progresses.
- Fallback: the local SF1 rule.
"""

from __future__ import annotations

import random
import zlib
from dataclasses import dataclass, field

from ..bus.messages import Message
from ..kernel import BehaviorGraph, DecideResult, InteractionContext, Step, first_enabled
from ..kernel.interaction import Interaction, Result
from .base import chain, exchange, one_of, receive_one


class Candidacy(Message, frozen=True, kw_only=True, tag="sf5.candidacy"):
    """A member stands for leader with a number."""

    number: int


class Pick(Message, frozen=True, kw_only=True, tag="sf5.pick"):
    """The leader's random pick."""

    choice: str


@dataclass
class Election:
    """What the steps of one election share."""

    candidacies: dict[str, Candidacy] = field(default_factory=dict)
    leader: str = ""


def _seed(*parts: str) -> int:
    return zlib.crc32("|".join(parts).encode())


class Stand(Step[Election]):
    """Stand with a number drawn from the instance and this member's id; collect everyone's."""

    async def run(self) -> None:
        ctx = self.ctx
        number = random.Random(_seed(ctx.instance, ctx.me)).randrange(1 << 30)
        self.state.candidacies = await exchange(ctx, Candidacy(sender=ctx.me, number=number), Candidacy)


class Elect(Step[Election]):
    """The highest number leads (ties to the lower id)."""

    async def run(self) -> None:
        got = self.state.candidacies
        self.state.leader = max(got, key=lambda r: (got[r].number, [-ord(ch) for ch in r]))


class PickNext(Step[Election]):
    """The leader picks at random and tells all."""

    async def run(self) -> None:
        ctx = self.ctx
        if self.state.leader == ctx.me:
            choice = random.Random(_seed(ctx.instance)).choice(list(ctx.candidates))
            await ctx.channel.send(Pick(sender=ctx.me, choice=choice))
            ctx.result = DecideResult(choice)


class AwaitPick(Step[Election]):
    """The others adopt the leader's pick."""

    async def run(self) -> None:
        ctx = self.ctx
        if ctx.result is None:
            check = one_of(ctx.behavior.next, "pick")
            msg = await receive_one(ctx, Pick, self.state.leader, valid=lambda m: check(m.choice))
            ctx.result = DecideResult(msg.choice)


def _fallback(ctx: InteractionContext[Election]) -> Result | None:
    return DecideResult(first_enabled(ctx.candidates)) if ctx.candidates else None


INTERACTION = Interaction(
    "SF5",
    "decide",
    BehaviorGraph(chain("stand", "elect", "pick", "announce"), "stand"),
    {"stand": Stand, "elect": Elect, "pick": PickNext, "announce": AwaitPick},
    Election,
    timeout=5.0,
    fallback=_fallback,
    doc=__doc__ or "",
)
