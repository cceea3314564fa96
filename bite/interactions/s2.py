"""S2, market allocation: the auctioneer calls for bids, members bid, the auctioneer awards.

Graph (recursive: the auctioneer is allocated through SF2)::

    s2 ──allocate (SF2)──┬── auctioneer: call_for_bids → collect_bids → award
                         └── bidder:     await_call → bid → await_award

Each member bids a cost for every child: the world-model fact ``cost_<child>`` when the spec
declares one (say, a robot's distance to a role's slot), else a neutral cost (its rank among the
members' ids against the child's position). The auctioneer awards greedily, cheapest bid first,
one robot per child while robots last; robots left over go where SF2 would put them, never past a
child's ``members`` cap.

- Messages: 1 call + (N-1) bids + 1 award = N+1; bids go to the auctioneer's inbox (3N-1
  receptions). Rounds: 3. No fixed bid window: the auctioneer
  closes as soon as every live member has bid.
- Agreement: everyone adopts the award. Validity: every member gets at most one child; the
  children are covered while robots last.
- Termination: dead bidders drop out; bidders whose auctioneer dies fail over at once; bounded by
  the 5 s timeout. Partition: the side without the auctioneer falls back.
- Fallback: SF2's rule by id.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from ..bus.messages import Message
from ..kernel import AllocateResult, BehaviorGraph, InteractionContext, Step, allocate_by_ids
from ..kernel.interaction import Interaction, Result
from .base import receive_from, receive_one, role_holder, roles


class CallForBids(Message, frozen=True, kw_only=True, tag="s2.call"):
    """The auctioneer opens the auction on these children."""

    children: list[str]


class Bid(Message, frozen=True, kw_only=True, tag="s2.bid"):
    """One member's cost for each child."""

    costs: dict[str, float]


class Award(Message, frozen=True, kw_only=True, tag="s2.award"):
    """The auctioneer's assignment: robot -> child."""

    assignment: dict[str, str]


@dataclass
class Auction:
    """What the steps of one auction share."""

    bids: dict[str, dict[str, float]] = field(default_factory=dict)  # the auctioneer's: robot -> costs
    children: list[str] = field(default_factory=list)  # a bidder's: the children called for


def _costs(ctx: InteractionContext[Auction], children: list[str]) -> dict[str, float]:
    rank = sorted(ctx.members).index(ctx.me) if ctx.me in ctx.members else 0
    out = {}
    for i, child in enumerate(children):
        v = ctx.facts.get(f"cost_{child}")
        out[child] = float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) else float(abs(rank - i))
    return out


class CallBids(Step[Auction]):
    """Call for bids, and enter the auctioneer's own."""

    async def run(self) -> None:
        ctx = self.ctx
        children = [c.name for c in ctx.children]
        self.state.bids = {ctx.me: _costs(ctx, children)}
        await ctx.channel.send(CallForBids(sender=ctx.me, children=children))


class CollectBids(Step[Auction]):
    """Wait for a bid from every live member."""

    async def run(self) -> None:
        ctx = self.ctx
        others = set(ctx.members) - {ctx.me}
        if others:
            for sender, msg in (await receive_from(ctx, Bid, others)).items():
                self.state.bids[sender] = msg.costs


class AwardStep(Step[Auction]):
    """Award greedily, cheapest bid first; robots left over go where SF2 would put them."""

    async def run(self) -> None:
        ctx = self.ctx
        bids = self.state.bids
        order = [c.name for c in ctx.children]
        cap = {c.name: c.members for c in ctx.children}
        offers = sorted(
            (cost, robot, order.index(child), child)
            for robot, cs in bids.items()
            for child, cost in cs.items()
            if child in cap
        )
        assignment: dict[str, str] = {}
        taken: dict[str, int] = {}
        for _, robot, _, child in offers:
            if robot not in assignment and child not in taken and cap[child] != 0:
                assignment[robot] = child
                taken[child] = 1
        left = [r for r in sorted(bids) if r not in assignment]
        if left:  # the rest where SF2 would put them, within each child's `members` cap
            assignment.update(allocate_by_ids(left, ctx.children, taken=taken))
        await ctx.channel.send(Award(sender=ctx.me, assignment=assignment))
        ctx.result = AllocateResult(assignment)


class AwaitCall(Step[Auction]):
    """Wait for the auctioneer's call."""

    async def run(self) -> None:
        msg = await receive_one(self.ctx, CallForBids, role_holder(self.ctx, "auctioneer"))
        self.state.children = list(msg.children)


class BidStep(Step[Auction]):
    """Send this member's costs."""

    async def run(self) -> None:
        ctx = self.ctx
        bid = Bid(sender=ctx.me, costs=_costs(ctx, self.state.children))
        await ctx.channel.send_to(role_holder(ctx, "auctioneer"), bid)  # to the auctioneer alone


class AwaitAward(Step[Auction]):
    """Adopt the auctioneer's award."""

    async def run(self) -> None:
        ctx = self.ctx
        msg = await receive_one(ctx, Award, role_holder(ctx, "auctioneer"), valid=lambda m: _award_problem(ctx, m))
        ctx.result = AllocateResult(dict(msg.assignment))


def _award_problem(ctx: InteractionContext[Auction], award: Award) -> str:
    """Why an award cannot be adopted ("" when it can): unknown children or robots, caps exceeded."""
    caps = {c.name: c.members for c in ctx.children}
    if not set(award.assignment.values()) <= set(caps):
        return "names a child that is not one"
    for child, cap in caps.items():
        if cap is not None and sum(1 for c in award.assignment.values() if c == child) > cap:
            return "exceeds a members cap"
    return ""


def _fallback(ctx: InteractionContext[Auction]) -> Result | None:
    return AllocateResult(allocate_by_ids(ctx.members, ctx.children))


INTERACTION = Interaction(
    "S2",
    "allocate",
    BehaviorGraph(
        roles(
            "s2",
            "auctioneer",
            ["call_for_bids", "collect_bids", "award"],
            "bidder",
            ["await_call", "bid", "await_award"],
        ),
        "s2",
    ),
    {
        "call_for_bids": CallBids,
        "collect_bids": CollectBids,
        "award": AwardStep,
        "await_call": AwaitCall,
        "bid": BidStep,
        "await_award": AwaitAward,
    },
    Auction,
    timeout=5.0,
    fallback=_fallback,
    doc=__doc__ or "",
)
