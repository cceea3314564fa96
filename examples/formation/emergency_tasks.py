"""Taskwork of the formation emergency: a follower that spots an obstacle, and the regroup.

The obstacle stands at ``obstacle_at`` mm along the course, seen only by the robot holding the
right-hand slot of the triangle: its own perception (``obstacle`` is ``merge: local``), which
its teammates do not share. Seeing it raises the triangle's interrupt: the whole team halts and
regroups (:class:`Regroup`), then goes on.
"""

from __future__ import annotations

from formation_tasks import Follow

from bite import Reading, Taskwork


class Spotter(Follow):
    """Follow as usual; once past ``obstacle_at`` (and before the team has cleared it), see it."""

    def step(self, r: Reading) -> bool:
        at = float(self.ctx.params.get("obstacle_at", 2000))
        if r.x >= at and not self.ctx.facts.get("cleared") and not self.ctx.facts.get("obstacle"):
            self.ctx.set_fact("obstacle", 1)
        return super().step(r)


class Regroup(Taskwork):
    """Halt where it stands, head forward, for ``seconds`` of robot time; then the obstacle is
    behind the team (``cleared``, shared) and this robot no longer sees it."""

    async def run(self) -> None:
        self.ctx.robot.stop()
        self.ctx.robot.head(0.0)
        await self.ctx.clock.sleep(float(self.ctx.params.get("seconds", 1.0)))
        self.ctx.set_facts({"obstacle": 0, "cleared": 1})
