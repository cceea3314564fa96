"""Taskwork used by spec tests (imported from the spec's folder)."""

from bite import Taskwork


class Wait(Taskwork):
    """Finishes after a short time of the robot's clock."""

    async def run(self) -> None:
        await self.ctx.clock.sleep(float(self.ctx.params.get("seconds", 0.05)))
