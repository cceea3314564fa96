"""User-defined protocols, outside the bite package, named in specs as my_protocols:LAST and :WISH.

WISH declares its own message class and never registers it: it reaches every member (over real
Zenoh in tests/test_protocols_zenoh.py) only because declaring a Message subclass is enough.
"""

from collections import Counter
from dataclasses import dataclass, field

from bite import Interaction, Step
from bite.bus import Message
from bite.interactions.base import chain, exchange, single_step
from bite.kernel import DECISION, BehaviorGraph, DecideResult

SEEN: list[str] = []


class PickLast(Step):
    """Choose the last enabled candidate, and note which decision the step ran for."""

    async def run(self) -> None:
        SEEN.append(DECISION.get())
        self.ctx.result = DecideResult(self.ctx.candidates[-1])


LAST = single_step("LAST", "decide", PickLast, talks=False, doc="picks the last enabled candidate")


class Wish(Message, frozen=True, kw_only=True, tag="my.wish"):
    """The candidate one member would like."""

    choice: str


@dataclass
class Wishes:
    """Every member's wish, by sender."""

    got: dict[str, Wish] = field(default_factory=dict)


class Share(Step[Wishes]):
    """Wish for the last candidate; collect every live member's wish."""

    async def run(self) -> None:
        ctx = self.ctx
        self.state.got = await exchange(ctx, Wish(sender=ctx.me, choice=ctx.candidates[-1]), Wish)


class Grant(Step[Wishes]):
    """The most wished-for candidate (ties to graph order)."""

    async def run(self) -> None:
        ctx = self.ctx
        votes = Counter(w.choice for w in self.state.got.values())
        ctx.result = DecideResult(max(ctx.candidates, key=lambda c: (votes[c], -ctx.candidates.index(c))))


WISH = Interaction(
    "WISH",
    "decide",
    BehaviorGraph(chain("share", "grant"), "share"),
    {"share": Share, "grant": Grant},
    Wishes,
    timeout=5.0,
    fallback=lambda ctx: DecideResult(ctx.candidates[0]),  # a wish that did not decode would end here
    doc="every member wishes for the last candidate; the most wished-for wins",
)
