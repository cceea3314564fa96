"""A user protocol declared wrongly, for the construction-check tests (copied next to a spec).

Its graph has a node ``choose`` with no step, and a step ``chose`` that names no node: importing
this module raises ProtocolError at the ``BROKEN = Interaction(`` line.
"""

from bite import Interaction, Step
from bite.interactions.base import chain
from bite.kernel import BehaviorGraph, DecideResult


class Share(Step):
    """Does nothing: the test never gets as far as running it."""


class Choose(Step):
    """Would decide, if it were bound to its node."""

    async def run(self) -> None:
        self.ctx.result = DecideResult(self.ctx.candidates[0])


BROKEN = Interaction(
    "BROKEN",
    "decide",
    BehaviorGraph(chain("share", "choose"), "share"),
    {"share": Share, "chose": Choose},
)
