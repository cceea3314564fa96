"""A simulated team of ROS 2 bases for ``bite run SPEC --driver ros2``.

The fleet runs one :class:`~bite.robots.ros2.sim.Ros2Sim` in the ``bite run`` process, one base per
robot of the team at its start pose, and points each robot's driver options at its base
(namespace ``/<id>``, the fleet's domain, frame ``map``). Its :attr:`Ros2Fleet.world` mirrors the
bases' true poses (bodies it never integrates itself, moved by the truth poller among
:attr:`Ros2Fleet.services`), so the run's distances, collisions and plots are ground truth, not
what the agents believe.

A simulated team should neither find nor be found by real robots: unless the environment says
otherwise, the fleet keeps DDS discovery on this machine (``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``,
inherited by agent processes it spawns).
"""

from __future__ import annotations

import asyncio
import math
import os
from collections.abc import AsyncIterator, Callable, Coroutine
from contextlib import asynccontextmanager
from typing import TYPE_CHECKING, Any

import msgspec

from ...errors import ConfigError
from ..kinematic import KinematicWorld
from .options import Ros2Options
from .runtime import check, domain_of
from .sim import Ros2Sim

if TYPE_CHECKING:
    from ..seam import TeamContext

__all__ = ["Ros2Fleet", "open_fleet"]

TRUTH_PERIOD = 0.05  # s: how often the world mirrors the bases
PATH_STEP = 20.0  # mm: a path point every this far (as the kinematic world records its own)


class Ros2Fleet:
    """The simulated bases of one team run, and the world that mirrors them."""

    def __init__(self, sim: Ros2Sim, options: dict[str, Ros2Options], world: KinematicWorld) -> None:
        self.sim = sim
        self._options = options
        self.world: KinematicWorld | None = world
        self.services: list[Callable[[], Coroutine[Any, Any, None]]] = [self._mirror, world.run]

    def options(self, robot: str) -> msgspec.Struct:
        """``robot``'s driver options, pointing at its simulated base."""
        return self._options[robot]

    async def _mirror(self) -> None:
        world = self.world
        assert world is not None
        while True:
            for robot, (x, y, heading) in self.sim.poses().items():
                body = world.body(robot)  # a body of the world's own, not a ghost: its path is the truth
                body.x, body.y, body.heading = x, y, heading
                if not body.path or math.dist(body.path[-1], (x, y)) > PATH_STEP:
                    body.path.append((x, y))
            world.poke()  # a step: collisions are counted
            await asyncio.sleep(TRUTH_PERIOD)


@asynccontextmanager
async def open_fleet(team: TeamContext) -> AsyncIterator[Ros2Fleet]:
    """Start a base per robot of ``team`` (ConfigError when rclpy is missing), stop them after."""
    missing = check()
    if missing:
        raise ConfigError(missing)
    given = {r: o for r, o in team.options.items() if isinstance(o, Ros2Options)}
    domains = {o.domain for o in given.values() if o.domain is not None}
    if len(domains) > 1:
        raise ConfigError(f"the simulated ROS 2 bases share one domain, not {sorted(domains)}")
    domain = domain_of(domains.pop() if domains else None)
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    options = {
        r: msgspec.structs.replace(given.get(r, Ros2Options()), namespace=f"/{r}", domain=domain, frame="map")
        for r in team.robots
    }
    sim = Ros2Sim([(r, team.poses[r]) for r in team.robots], domain=domain, speed=team.speed)
    world = KinematicWorld(speed=team.speed)
    for robot in team.robots:
        world.body(robot, *team.poses[robot]).path.append(team.poses[robot][:2])
    await asyncio.to_thread(sim.start)
    try:
        yield Ros2Fleet(sim, options, world)
    finally:
        await asyncio.to_thread(sim.close)
