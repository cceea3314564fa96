"""A user-defined protocol, outside the bite package, named in specs as my_protocols:LAST."""

from bite.interactions.base import single_step
from bite.kernel import DECISION, DecideResult, Step

SEEN: list[str] = []


class PickLast(Step):
    """Choose the last enabled candidate, and note which decision the step ran for."""

    async def run(self) -> None:
        SEEN.append(DECISION.get())
        self.ctx.result = DecideResult(self.ctx.candidates[-1])


LAST = single_step("LAST", "decide", PickLast, talks=False, doc="picks the last enabled candidate")
