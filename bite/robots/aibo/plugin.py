"""The AIBO as a bite driver: its options, how one is built, and a fleet of simulated AIBOs.

Registered as ``aibo`` in the ``bite.drivers`` entry-point group. Building imports the Tekkotsu
adapter and its camera stack (numpy, Pillow) only then.
"""

from __future__ import annotations

from collections.abc import AsyncIterator, Mapping
from contextlib import asynccontextmanager
from dataclasses import replace
from typing import TYPE_CHECKING, Annotated, Literal

import msgspec

from ..kinematic import KinematicWorld
from ..seam import Built, DriverContext, DriverPlugin, Fleet, Scalar, Service, TeamContext

if TYPE_CHECKING:
    from .fleet import SimFleet

__all__ = ["DRIVER", "AiboOptions"]

Model = Literal["ERS-7", "ERS-210", "ERS-220"]
Flavor = Literal["2.4", "4.x", "5.x"]


class AiboOptions(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """A Sony AIBO running Tekkotsu (real, or ``bite aibo-sim``) at ``host``."""

    host: str = "127.0.1.1"
    model: Model = "ERS-7"
    flavor: Flavor | None = None  # None: detected (5.x, else 4.x)
    port_offset: Annotated[int, msgspec.Meta(ge=0, le=50000)] = 0
    perception: Literal["camera", "truth", "none"] = "camera"  # teammates: the robot's camera, or the sim's feed


def _colors(robots: tuple[str, ...], attributes: Mapping[str, Mapping[str, Scalar]]) -> dict[str, str]:
    """Each robot's camera marker: the spec's ``color`` where the camera knows it."""
    from .fleet import marker_colors

    wanted = {r: a.get("color") for r, a in attributes.items()}
    return marker_colors(robots, {r: None if c is None else str(c) for r, c in wanted.items()})


def build(options: AiboOptions, ctx: DriverContext) -> Built:
    """The Tekkotsu adapter of ``ctx.robot``'s AIBO."""
    from .adapter import AiboDriver
    from .protocol import PORTS

    aibo = AiboDriver(
        ctx.robot,
        options.host,
        model=options.model,
        flavor=options.flavor,
        ports=PORTS.shifted(options.port_offset),
        speed=ctx.speed,
        perception=options.perception,
        markers=_colors(ctx.robots, ctx.attributes),
        pose=ctx.pose,
    )
    return Built(aibo)


class _SimulatedAibos:
    """The fleet ``bite run --driver aibo`` runs: simulated AIBOs in one shared world."""

    def __init__(self, sims: SimFleet, options: dict[str, AiboOptions]) -> None:
        self._sims = sims
        self._options = options

    @property
    def world(self) -> KinematicWorld:
        return self._sims.world

    @property
    def services(self) -> list[Service]:
        return [self._sims.world.run]

    def options(self, robot: str) -> AiboOptions:
        offset = self._sims.config.ports.controller - 10020
        return msgspec.structs.replace(self._options[robot], host=self._sims.host(robot), port_offset=offset)


@asynccontextmanager
async def fleet(team: TeamContext) -> AsyncIterator[Fleet]:
    """Simulated AIBOs for ``team``'s robots; ``team.settings`` may be a FleetConfig (noise, seed, ports)."""
    from .fleet import FleetConfig, SimFleet, free_block

    base = team.settings if isinstance(team.settings, FleetConfig) else FleetConfig(seed=team.seed)
    options = {r: o for r, o in team.options.items() if isinstance(o, AiboOptions)}
    first = options[team.robots[0]]
    sims = SimFleet(
        [(r, team.poses[r]) for r in team.robots],
        replace(
            base,
            model=first.model,
            flavor=first.flavor or "5.x",
            speed=team.speed,
            block=free_block(base.ports, len(team.robots), base.block),
        ),
        _colors(team.robots, team.attributes),
    )
    await sims.start()
    try:
        yield _SimulatedAibos(sims, options)
    finally:
        await sims.close()


DRIVER = DriverPlugin(
    name="aibo",
    options=AiboOptions,
    build=build,
    summary="a Sony AIBO running Tekkotsu, over its TCP remote-control servers (bite run: simulated AIBOs)",
    fleet=fleet,
)
