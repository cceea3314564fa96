"""Taskwork of the mixed-driver survey: stand ready, then walk a straight leg by odometry.

Nothing here looks at a teammate or moves a head, so it runs the same on an AIBO, a Stage
pioneer or any robot whose driver gives odometry. Distances are mm, speeds mm/s.
"""

from __future__ import annotations

import math

from bite import Reading, Taskwork

SPEED = 150.0  # mm/s: within both an AIBO's (180) and a pioneer's (500) limits


class Ready(Taskwork):
    """Stand still for half a second of the robot's time."""

    async def run(self) -> None:
        self.ctx.robot.stop()
        await self.ctx.clock.sleep(0.5)


class Leg(Taskwork):
    """Walk ``distance`` mm straight (negative: backwards), holding the heading it started with."""

    async def setup(self) -> None:
        start = self.ctx.robot.latest
        self.origin = (start.x, start.y)
        self.heading = start.heading
        self.distance = float(self.ctx.params.get("distance", 1000))
        self.ctx.set_fact("walked", 0)

    def step(self, r: Reading) -> bool:
        walked = math.dist(self.origin, (r.x, r.y))
        self.ctx.set_fact("walked", round(walked))
        if walked >= abs(self.distance):
            self.ctx.robot.stop()
            return True
        drift = math.atan2(math.sin(self.heading - r.heading), math.cos(self.heading - r.heading))
        self.ctx.robot.walk(math.copysign(SPEED, self.distance), 0.0, 2.0 * drift)
        return False
