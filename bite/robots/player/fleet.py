"""A real Player server running Stage for a whole team, started by ``bite run --driver player``.

:func:`find_player` looks for the ``player`` binary: an explicit prefix, then
``PLAYER_STAGE_PREFIX``, then ``PATH``, then ``/opt/player-stage``. :class:`StageFleet` writes a
world for the team (:mod:`.world`) into its work folder, starts ``player`` on free loopback-reachable
ports (robot *i* on ``base + i``), waits until every port answers, and stops the server on exit
(SIGTERM, then SIGKILL after a grace period).

Ground truth: the world gives every pioneer ``gps`` localisation, so its odometry is its true
pose. The fleet's ``world`` is a :class:`~bite.robots.KinematicWorld` whose bodies are mirrors of
the Stage robots, fed by one extra connection per robot (:meth:`StageFleet.watch`, a service run
beside the team): distances walked, collisions and plots come from it as they do from the AIBO
simulator's world.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import os
import random
import shutil
import signal
import socket
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import msgspec
import structlog

from ...errors import BiteError, WireError
from ..kinematic import KinematicWorld, Limits
from ..seam import Service
from . import xdr
from .client import PlayerClient, PlayerError
from .driver import PlayerOptions
from .world import stage_robots, write_stage_world
from .xdr import Header, Interf

__all__ = ["INSTALL_HINT", "StageFleet", "find_player", "free_ports", "player_env", "wait_for_server"]

_log = structlog.get_logger("bite.player")

DEFAULT_PREFIX = Path("/opt/player-stage")
INSTALL_HINT = (
    "no Player server found: install Player 3.x with the Stage plugin and put `player` on PATH,"
    " or give its install prefix (--player-prefix DIR or PLAYER_STAGE_PREFIX)"
)


def find_player(prefix: str | Path | None = None) -> Path | None:
    """The ``player`` binary to run, or None: ``prefix``/bin, ``$PLAYER_STAGE_PREFIX``/bin, PATH,
    then /opt/player-stage/bin."""
    candidates: list[Path] = []
    if prefix:
        candidates.append(Path(prefix) / "bin" / "player")
    env = os.environ.get("PLAYER_STAGE_PREFIX")
    if env:
        candidates.append(Path(env) / "bin" / "player")
    on_path = shutil.which("player")
    if on_path:
        candidates.append(Path(on_path))
    candidates.append(DEFAULT_PREFIX / "bin" / "player")
    if prefix:  # an explicit prefix that has no player is not silently replaced by another one
        candidates = candidates[:1]
    return next((c for c in candidates if c.is_file() and os.access(c, os.X_OK)), None)


def player_env(binary: Path) -> dict[str, str]:
    """The environment ``player`` needs from its prefix: its libraries and Stage's data."""
    prefix = binary.resolve().parent.parent
    env = dict(os.environ)
    env.pop("DISPLAY", None)  # headless: never open a window
    for var, sub in (("LD_LIBRARY_PATH", "lib"), ("STAGEPATH", "share/stage")):
        if (prefix / sub).is_dir():
            env[var] = f"{prefix / sub}:{env[var]}" if env.get(var) else str(prefix / sub)
    return env


def stage_includes(binary: Path) -> str:
    """The folder holding Stage's pioneer.inc for this install (its prefix's share/stage/worlds)."""
    return str(binary.resolve().parent.parent / "share" / "stage" / "worlds")


def free_ports(count: int, *, host: str = "127.0.0.1", tries: int = 50) -> int:
    """A base port whose next ``count`` ports are free (checked by binding each); OSError if none."""
    rng = random.Random()
    for _ in range(tries):
        base = rng.randrange(20000, 60000 - count)
        socks: list[socket.socket] = []
        try:
            for p in range(base, base + count):
                s = socket.socket()
                socks.append(s)
                s.bind(("", p))  # player listens on every address: the port must be free on all
            return base
        except OSError:
            continue
        finally:
            for s in socks:
                s.close()
    raise OSError(f"no {count} consecutive free ports")


# player runs under a small shell guard: it exits with player, and kills player when its stdin (a
# pipe from bite) closes, so a bite that dies without its orderly shutdown leaves no server behind
# (a background job's stdin is /dev/null in sh: the pipe is kept as fd 3 for it)
_GUARD = '''exec 3<&0
"$1" "$2" </dev/null & pid=$!
(read -r _ <&3; kill -TERM "$pid" 2>/dev/null) &
wait "$pid"'''


def _signal_group(p: asyncio.subprocess.Process, sig: signal.Signals) -> None:
    """Signal player's guard and everything it started (its own session's process group)."""
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.killpg(p.pid, sig)


async def wait_for_server(port: int, process: asyncio.subprocess.Process | None = None) -> None:
    """Return once a Player server on 127.0.0.1:``port`` sends its banner (retrying with a short
    backoff; bound it with a timeout). BiteError if ``process`` exits meanwhile."""
    delay = 0.02
    while True:
        if process is not None and process.returncode is not None:
            raise BiteError("player exited")
        try:
            async with PlayerClient("127.0.0.1", port, timeout=1.0):
                return
        except (OSError, PlayerError):
            await asyncio.sleep(delay)
            delay = min(0.2, delay * 2)


class StageFleet:
    """Player with Stage for a team; an async context manager (the server runs inside it)."""

    def __init__(
        self,
        robots: Sequence[str],
        poses: Mapping[str, tuple[float, float, float]],
        attributes: Mapping[str, Mapping[str, Any]],
        *,
        workdir: Path,
        speed: float = 1.0,
        options: Mapping[str, PlayerOptions] | None = None,
        prefix: str | Path | None = None,
        start_timeout: float = 20.0,
        team: Sequence[str] | None = None,
    ) -> None:
        self.robots = list(robots)
        self.team = list(team or robots)  # the whole team in spec order: fiducial ids follow it
        self.poses = dict(poses)
        self.attributes = attributes
        self.workdir = workdir
        self.speed = speed
        self._options = dict(options or {})
        self.prefix = prefix
        self.start_timeout = start_timeout
        self.base = 0
        self.process: asyncio.subprocess.Process | None = None
        # bodies closer than two radii count as a collision: a pioneer is 440 x 380 mm
        self.world: KinematicWorld | None = KinematicWorld(speed=speed, limits=Limits(radius=200.0))
        for r in self.robots:  # bodies without a driver: never moved here but by the mirror
            self.world.body(r, *self.poses.get(r, (0.0, 0.0, 0.0)))
        self.services: list[Service] = [self.watch]
        self.truth_updates = 0

    def options(self, robot: str) -> PlayerOptions:
        """``robot``'s driver options, pointing at its simulated pioneer."""
        base = self._options.get(robot, PlayerOptions())
        return msgspec.structs.replace(base, host="127.0.0.1", port=self.base + self.robots.index(robot), index=0)

    @property
    def log_path(self) -> Path:
        return self.workdir / "player.log"

    async def __aenter__(self) -> StageFleet:
        await self.start()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    async def start(self) -> None:
        """Write the world, start player, wait until every robot's port answers with a banner.

        BiteError with the install hint when no player is found, or with the server log's tail
        when it exits or stays silent past ``start_timeout``.
        """
        binary = find_player(self.prefix)
        if binary is None:
            raise BiteError(INSTALL_HINT)
        self.base = free_ports(len(self.robots))
        robots = stage_robots(self.robots, self.poses, self.attributes, self.team)
        write_stage_world(self.workdir, robots, port=self.base, speedup=self.speed, includes=stage_includes(binary))
        await self._spawn(binary)
        _log.info("stage_started", base=self.base, robots=len(self.robots), speed=self.speed, world=str(self.workdir))

    async def restart(self) -> None:
        """Stop player and start it again on the same ports and world (the robots back at their
        start poses, simulated time from 0): what a server restart looks like to the drivers."""
        binary = find_player(self.prefix)
        if binary is None:
            raise BiteError(INSTALL_HINT)
        await self.close()
        await self._spawn(binary)

    async def _spawn(self, binary: Path) -> None:
        log = self.log_path.open("ab")
        try:
            self.process = await asyncio.create_subprocess_exec(
                "sh",
                "-c",
                _GUARD,
                "player-guard",
                str(binary),
                "robots.cfg",
                cwd=self.workdir,
                env=player_env(binary),
                stdin=asyncio.subprocess.PIPE,  # the guard's tie to bite: its end kills player
                stdout=log,
                stderr=asyncio.subprocess.STDOUT,
                start_new_session=True,  # a Ctrl-C to bite does not reach it: bite stops it in order
            )
        finally:
            log.close()
        try:
            async with asyncio.timeout(self.start_timeout):
                for i in range(len(self.robots)):
                    await self._wait_port(self.base + i)
        except (TimeoutError, BiteError) as exc:
            await self.close()
            tail = self.log_path.read_text(errors="replace").strip().splitlines()[-5:]
            why = "exited" if isinstance(exc, BiteError) else f"did not answer within {self.start_timeout:g} s"
            raise BiteError(f"player ({binary}) {why}; its log {self.log_path} ends: " + " | ".join(tail)) from None

    async def kill(self) -> None:
        """SIGKILL the server at once (for tests of a server dying mid-mission)."""
        p, self.process = self.process, None
        if p is not None and p.returncode is None:
            _signal_group(p, signal.SIGKILL)
            await p.wait()

    async def _wait_port(self, port: int) -> None:
        await wait_for_server(port, self.process)

    async def close(self) -> None:
        """Stop player: SIGTERM, then SIGKILL after 5 s."""
        p, self.process = self.process, None
        if p is None or p.returncode is not None:
            return
        _signal_group(p, signal.SIGTERM)
        try:
            async with asyncio.timeout(5.0):
                await p.wait()
        except TimeoutError:
            _signal_group(p, signal.SIGKILL)
            await p.wait()

    async def watch(self) -> None:
        """Mirror every robot's true pose into ``world`` until cancelled (a lost connection is
        retried: the team's drivers report the robot lost, not the mirror)."""
        async with asyncio.TaskGroup() as tg:
            for i, r in enumerate(self.robots):
                tg.create_task(self._watch(r, self.base + i), name=f"stage:truth:{r}")

    async def _watch(self, robot: str, port: int) -> None:
        last_t: list[float] = []

        def on_data(head: Header, body: bytes) -> None:
            if head.interf != Interf.POSITION2D or head.subtype != xdr.POSITION2D_DATA_STATE:
                return
            p = xdr.decode_position2d(body)
            self._mirror(robot, 1000.0 * p.px, 1000.0 * p.py, p.pa, head.timestamp, last_t)

        while True:
            try:
                async with PlayerClient("127.0.0.1", port, timeout=2.0, on_data=on_data) as c:
                    await c.replace_rule()
                    await c.subscribe(Interf.POSITION2D, 0)
                    await c.closed.wait()
            except (OSError, PlayerError, WireError):
                pass
            await asyncio.sleep(0.5)

    def _mirror(self, robot: str, x: float, y: float, a: float, t: float, last_t: list[float]) -> None:
        world = self.world
        assert world is not None
        b = world.body(robot)
        b.x, b.y, b.heading = x, y, a
        if not b.path or math.dist(b.path[-1], (x, y)) > 20:
            b.path.append((x, y))
        self.truth_updates += 1
        if robot == self.robots[0]:  # one robot's stamps step the mirror's clock and collision count
            dt = t - last_t[0] if last_t else 0.0
            last_t[:] = [t]
            world.step(max(0.0, dt))
