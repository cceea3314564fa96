"""The ``site-cut`` fault: a team spread over a mesh of routers, one site cut off from the others.

For this fault the run deploys a mesh instead of one router: :data:`SITES` sites (fewer when the
team is smaller), each a ``bite router`` process of its own, robots placed round-robin in team
order (site *k* serves robots *k*, *k* + K, ...). Every pair of sites is linked once, site *j*
connecting to site *i* < *j* through a :class:`~bite.chaos.proxy.LinkProxy`, so the nemesis can
cut the links between routers while every robot keeps its own link to its site's router: the
robots of the cut site still hear each other, the rest of the team hears none of them, which a
robot-side ``partition`` cannot show. Site 0 is the operator's (the tap records there) and is
never the one cut.

When the cut heals, the routers' links come back (a router retries a lost link), so the run also
shows how the team reconciles a site that went on alone, as under ``partition``.
"""

from __future__ import annotations

import asyncio
import random
from collections.abc import Sequence
from pathlib import Path

from ..bus.session import free_port
from .nemesis import FaultPlan
from .procs import RouterProcess
from .proxy import LinkProxy

__all__ = ["SITES", "SiteMesh", "cut_plan", "site_of"]

SITES = 3


def _count(robots: Sequence[str]) -> int:
    return max(2, min(SITES, len(robots)))


def site_of(robots: Sequence[str], robot: str) -> int:
    """The site that serves ``robot`` (round-robin in team order)."""
    return list(robots).index(robot) % _count(robots)


def cut_plan(seed: int, robots: Sequence[str], lease_s: float, at: float) -> FaultPlan:
    """Cut one site other than site 0 off for 0.5-3 x lease; its robots are the plan's targets."""
    rng = random.Random(f"site-cut:{seed}")
    site = rng.randint(1, _count(robots) - 1)
    cut = tuple(r for r in robots if site_of(robots, r) == site)
    duration = round(rng.uniform(0.5, 3.0) * lease_s, 2)
    return FaultPlan("site-cut", seed, at, duration, cut, {"site": f"site{site}", "sites": str(_count(robots))})


class SiteMesh:
    """The routers of a ``site-cut`` run and the proxies on the links between them.

    :meth:`serve` runs the proxies (as tasks of the caller's group), :meth:`start_others` the
    routers but site 0's (``routers[0]``, started by the runner as its own),
    :meth:`cut` blackholes (or heals) every link of one site, :meth:`kill` stops the routers.
    """

    def __init__(self, robots: Sequence[str], folder: Path, seed: int = 0) -> None:
        self.robots = tuple(robots)
        self.folder = folder
        self.seed = seed
        self.ports = [free_port() for _ in range(_count(robots))]
        self.routers = [RouterProcess(self.ports[0], folder / "site0.log")]  # the others: serve()
        self.links: dict[tuple[int, int], LinkProxy] = {}  # (i, j): site j's link to site i < j

    def upstream(self, robot: str) -> tuple[str, int]:
        """The (host, port) of the router at ``robot``'s site."""
        return ("127.0.0.1", self.ports[site_of(self.robots, robot)])

    def serve(self, tg: asyncio.TaskGroup) -> list[asyncio.Task[None]]:
        """Relay every link between sites (tasks of ``tg``; cancel them to stop) and make the
        routers of the other sites, each linked through them to the sites before it."""
        k = len(self.ports)
        for j in range(1, k):
            for i in range(j):
                upstream = ("127.0.0.1", self.ports[i])
                self.links[(i, j)] = LinkProxy(f"site{j}->site{i}", upstream, seed=self.seed * 31 + i * 7 + j)
            links = [self.links[(i, j)].endpoint for i in range(j)]
            self.routers.append(RouterProcess(self.ports[j], self.folder / f"site{j}.log", connect=tuple(links)))
        return [tg.create_task(p.serve(), name=f"site-link:{p.name}") for p in self.links.values()]

    async def start_others(self) -> None:
        """Start the routers of the sites after site 0 (the harness's, which the runner starts
        first), in order, once :meth:`serve` relays the links they connect through."""
        for r in self.routers[1:]:
            await r.start()

    def cut(self, site: int, on: bool) -> None:
        """Blackhole (``on``) or heal every link between ``site`` and the other sites."""
        for (i, j), proxy in self.links.items():
            if site in (i, j):
                proxy.blackhole(on)

    async def kill(self) -> None:
        """Stop every site's router."""
        for r in self.routers:
            await r.kill()
