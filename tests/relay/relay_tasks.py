"""Taskwork of the relay: muster (stand still a moment), run a leg (walk ahead for a while)."""

from __future__ import annotations

from bite import Taskwork


class Muster(Taskwork):
    """Stand still for a quarter of a second, then say the team is ready."""

    async def run(self) -> None:
        self.ctx.robot.stop()
        await self.ctx.clock.sleep(0.25)
        self.ctx.set_fact("ready", True)


class Leg(Taskwork):
    """Walk ahead for two seconds of robot time, then count the leg."""

    async def run(self) -> None:
        self.ctx.robot.walk(150.0, 0.0, 0.0)
        await self.ctx.clock.sleep(2.0)
        self.ctx.robot.stop()
        self.ctx.set_fact("legs", float(self.ctx.params["leg"]))
