"""Taskwork of the formation example: get ready, search, lead, follow a slot.

The course runs along +x from x = 0, so a robot's progress is its x. Angles are radians, headings
counter-clockwise from +x; a slot is given behind and to the left of the robot followed.

The taskwork reads what the robot has (``ctx.robot.capabilities``): an AIBO pans its head to look
around and walks sideways; a robot without a head (a Player/Stage pioneer, whose fiducial finder
sees a half circle, or a ROS 2 base) is a wheeled base that cannot strafe either: it turns its body
to search, and steers its heading to reach a slot or hold its lane.
"""

from __future__ import annotations

import math

from bite import Driver, Reading, Taskwork

COURSE_SPEED = 150.0  # mm/s: the leader's pace, leaving followers room to catch up (an ERS-7 walks at most 160)
SWEEP = 1.55  # rad: how far the head pans either side while searching
BODY_SWEEP = 1.6  # rad: how far a robot without a head turns either side while searching
STEER = 0.6  # rad: how far off the course a wheeled base may head to reach its lane or slot


def _wrap(a: float) -> float:
    return math.atan2(math.sin(a), math.cos(a))


def _hold_heading(heading: float) -> float:
    return -2.0 * _wrap(heading)


def _legged(robot: Driver) -> bool:
    """Whether the robot pans a head and walks sideways (an AIBO), not a wheeled base."""
    return "head" in robot.capabilities


def _drive(robot: Driver, forward: float, strafe: float, heading: float) -> None:
    """Walk ``forward`` and ``strafe`` (mm/s) holding the course's heading; a wheeled base, which
    cannot strafe, heads off the course instead, so its forward motion carries it sideways."""
    if _legged(robot):
        robot.walk(forward, strafe, _hold_heading(heading))
        return
    want = max(-STEER, min(STEER, math.atan2(strafe, max(forward, 50.0))))
    robot.walk(forward, 0.0, _hold_heading(heading - want))


class GetReady(Taskwork):
    """Stand still, head forward, for half a second."""

    async def run(self) -> None:
        self.ctx.robot.stop()
        self.ctx.robot.head(0.0)
        self.ctx.set_fact("progress", self.ctx.robot.latest.x)
        await self.ctx.clock.sleep(0.5)


class Search(Taskwork):
    """Pan the head until every teammate has been seen; turn the body if a sweep is not enough."""

    async def setup(self) -> None:
        self.seen: set[str] = set()
        self.direction = 1.0
        self.sweeps = 0
        self.team = len(self.ctx.attributes) - 1
        self.head = "head" in self.ctx.robot.capabilities
        self.facing = self.ctx.robot.latest.heading
        self.ctx.set_fact("peers_seen", 0)

    def step(self, r: Reading) -> bool:
        before = len(self.seen)
        self.seen.update(s.robot for s in r.seen)
        if len(self.seen) != before:
            self.ctx.set_fact("peers_seen", len(self.seen))
        if not self.head:
            self._turn_body(r)
            return False
        if abs(r.head_pan - self.direction * SWEEP) < 0.05:
            self.direction = -self.direction
            self.sweeps += 1
        self.ctx.robot.head(self.direction * SWEEP)
        turn = 0.8 if self.sweeps >= 2 and len(self.seen) < self.team else 0.0
        self.ctx.robot.walk(0.0, 0.0, turn)
        return False

    def _turn_body(self, r: Reading) -> None:
        """No head: sweep the body's heading either side of where the search began (a robot that
        bumps into a teammate while turning turns back the other way), then turn round and round
        if two sweeps were not enough."""
        stalled = r.sensors.get("stall", 0.0) > 0
        if self.sweeps >= 2 and len(self.seen) < self.team:
            if stalled:
                self.direction = -self.direction
            self.ctx.robot.walk(0.0, 0.0, 0.8 * self.direction)
            return
        error = _wrap(self.facing + self.direction * BODY_SWEEP - r.heading)
        if abs(error) < 0.05 or stalled:
            self.direction = -self.direction
            self.sweeps += 1
        self.ctx.robot.walk(0.0, 0.0, max(-0.8, min(0.8, 2.0 * error)))

    async def stop(self) -> None:
        self.ctx.robot.stop()
        self.ctx.robot.head(0.0)


class Lead(Taskwork):
    """Walk the course straight at the course speed."""

    async def setup(self) -> None:
        self.lane = self.ctx.robot.latest.y
        self.ctx.robot.head(0.0)

    def step(self, r: Reading) -> bool:
        self.ctx.set_fact("progress", r.x)
        _drive(self.ctx.robot, COURSE_SPEED, 1.0 * (self.lane - r.y), r.heading)
        return False


class Follow(Taskwork):
    """Hold a slot ``behind`` mm behind and ``left`` mm left of the robot running ``target``.

    While the target is out of sight the follower slows down (a target abreast or behind then
    moves ahead into view) and sweeps its head to find it.
    """

    async def setup(self) -> None:
        p = self.ctx.params
        self.behind = float(p.get("behind", 500))
        self.left = float(p.get("left", 0))
        self.target_behavior = str(p["target"])
        self.target: str | None = None
        # where the target should be, in this robot's frame: ahead by behind, right by left
        self.want = (self.behind, -self.left)
        self.look = math.atan2(self.want[1], self.want[0])
        self.direction = 1.0
        self.ctx.robot.head(self.look)

    def step(self, r: Reading) -> bool:
        self.ctx.set_fact("progress", r.x)
        if self.target is None:
            who = sorted(self.ctx.who(self.target_behavior))
            self.target = who[0] if who else None
        sight = next((s for s in r.seen if s.robot == self.target), None)
        turn = _hold_heading(r.heading)
        if sight is None:
            if abs(r.head_pan - self.direction * SWEEP) < 0.05:
                self.direction = -self.direction
            self.ctx.robot.head(self.direction * SWEEP)
            self.ctx.robot.walk(0.5 * COURSE_SPEED, 0.0, turn)
            return False
        bearing = sight.bearing if _legged(self.ctx.robot) else sight.bearing + r.heading
        # a wheeled base steers off the course: its slot is measured along the course, not its body
        rel = (sight.distance * math.cos(bearing), sight.distance * math.sin(bearing))
        ex, ey = rel[0] - self.want[0], rel[1] - self.want[1]
        self.ctx.set_fact("formation_error", round(math.hypot(ex, ey), 1))
        # never walk backwards: a follower ahead of its slot holds back and lets the target pass
        _drive(self.ctx.robot, max(0.0, COURSE_SPEED + 1.2 * ex), 1.2 * ey, r.heading)
        self.ctx.robot.head(sight.bearing)
        return False
