"""The Player driver as a bite plugin (``player`` in the ``bite.drivers`` entry-point group).

``build`` gives one robot its :class:`~.driver.PlayerDriver`, with the team's fiducial ids
(robot *i* of the spec carries id *i* + 1, or its ``fiducial`` attribute). ``fleet`` starts a real
Player server running Stage for the robots ``bite run`` gives it (:class:`~.fleet.StageFleet`);
``check`` says what to install when no ``player`` binary is found.
"""

from __future__ import annotations

from collections.abc import AsyncIterator
from contextlib import asynccontextmanager

from ..seam import Built, DriverContext, DriverPlugin, Fleet, TeamContext
from .driver import PlayerDriver, PlayerOptions
from .fleet import INSTALL_HINT, StageFleet, find_player
from .world import fiducial_ids

__all__ = ["DRIVER", "build", "check", "fleet"]


def build(options: PlayerOptions, ctx: DriverContext) -> Built:
    """The driver of ``ctx.robot`` on the Player server its options name."""
    ids = fiducial_ids(ctx.robots, ctx.attributes)
    return Built(PlayerDriver(ctx.robot, options, fiducials={v: k for k, v in ids.items()}, speed=ctx.speed))


@asynccontextmanager
async def fleet(team: TeamContext) -> AsyncIterator[Fleet]:
    """A Player server running Stage with one pioneer per robot of ``team``, closed after."""
    options = {r: o for r, o in team.options.items() if isinstance(o, PlayerOptions)}
    order = list(team.attributes) if set(team.robots) <= set(team.attributes) else list(team.robots)
    sims = StageFleet(
        team.robots, team.poses, team.attributes, workdir=team.workdir, speed=team.speed, options=options, team=order
    )
    async with sims:
        yield sims


def check() -> str | None:
    """None when a ``player`` binary is found here, else what to install."""
    return None if find_player() is not None else INSTALL_HINT


DRIVER = DriverPlugin(
    name="player",
    options=PlayerOptions,
    build=build,
    summary="a robot served by a Player 3.x server over TCP (bite run: Stage pioneers on a Player server it starts)",
    fleet=fleet,
    check=check,
)
