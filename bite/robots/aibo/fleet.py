"""A team of simulated AIBOs in one shared world, each on its own loopback address."""

from __future__ import annotations

import random
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

from ..kinematic import KinematicWorld
from .camgeom import COLORS
from .daemon import loopback_host, port_free
from .protocol import PORTS, Ports
from .simulator import SimAibo

__all__ = ["FleetConfig", "SimFleet", "free_block", "marker_colors"]

_SPARE = ("pink", "blue", "orange", "yellow", "green")


def marker_colors(robots: Sequence[str], wanted: Mapping[str, str | None]) -> dict[str, str]:
    """Each robot's marker colour: its own (a spec's ``color``) when the camera knows it, else a spare one."""
    out = {r: str(c) for r, c in wanted.items() if r in robots and c in COLORS}
    spare = [c for c in _SPARE if c not in out.values()]
    for r in robots:
        if r not in out and spare:
            out[r] = spare.pop(0)
    return out


@dataclass(frozen=True)
class FleetConfig:
    """How the simulated robots are set up."""

    model: str = "ERS-7"
    flavor: str = "5.x"
    block: str = "127.0.1"  # robot i listens on <block>.i
    ports: Ports = PORTS
    speed: float = 1.0
    noise: tuple[float, float] = (0.0, 0.0)
    seed: int = 0
    startup_delay: float = 0.2
    bind: str | None = None  # every robot on this address (robot i's ports shifted by i * stride)
    stride: int = 100
    perception: str = "camera"  # how the adapters see teammates: camera, truth (the 10090 feed) or none


def free_block(ports: Ports, count: int, preferred: str = "127.0.1") -> str:
    """A 127.x.y block whose first ``count`` addresses have Tekkotsu's ports free."""
    rng = random.Random()
    candidates = [preferred] + [f"127.{rng.randint(2, 250)}.{rng.randint(2, 250)}" for _ in range(20)]
    for block in candidates:
        if all(
            port_free(loopback_host(i + 1, block), p) for i in range(count) for p in (ports.controller, ports.estop)
        ):
            return block
    raise OSError("no free loopback block for the simulated robots")


class SimFleet:
    """Simulated AIBOs named after the spec's robots, at their start poses."""

    def __init__(
        self,
        robots: Sequence[tuple[str, tuple[float, float, float]]],
        config: FleetConfig,
        markers: Mapping[str, str | None] | None = None,
    ) -> None:
        self.config = config
        self.markers = marker_colors([r for r, _ in robots], markers or {})
        self.world = KinematicWorld(speed=config.speed, noise=config.noise, seed=config.seed)
        self.sims: dict[str, SimAibo] = {}
        for i, (robot, pose) in enumerate(robots):
            host = config.bind or loopback_host(i + 1, config.block)
            ports = config.ports.shifted(i * config.stride) if config.bind else config.ports
            self.sims[robot] = SimAibo(
                self.world,
                robot,
                host,
                model=config.model,
                flavor=config.flavor,
                ports=ports,
                startup_delay=config.startup_delay,
                pose=pose,
                markers=self.markers,
            )

    def host(self, robot: str) -> str:
        """Where ``robot``'s simulator listens."""
        return self.sims[robot].host

    async def start(self) -> None:
        """Boot every robot (OSError if an address is taken)."""
        for sim in self.sims.values():
            await sim.start()

    async def close(self) -> None:
        """Power every robot off."""
        for sim in self.sims.values():
            await sim.close()
