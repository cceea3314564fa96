"""A simple 2D kinematic world: robots move as commanded, and perceive teammates in view.

It is the stand-in robot of the foundation (the Tekkotsu AIBO adapter and its simulator come
later). Planar kinematics from body velocities, clamped to an ERS-7's limits under Tekkotsu's
default walk (160 mm/s forward, 156 mm/s backward, 103 mm/s sideways, 2.03 rad/s turning: the
walk file Tekkotsu loads, as the simulated AIBO uses them too); the head pans toward its command at a bounded speed; a
teammate is *seen* when it is within range and inside the head's field of view, so searching
really means turning the head.

One world holds every robot of a team run in one process. When each agent runs in its own
process, each has a world of its own where the teammates are *ghosts*: their poses come from
what they publish (:meth:`KinematicWorld.place`), and only the local robot is integrated.

``speed`` scales time: the world (and every driver's clock) runs that many times faster than
real time. Perception noise (``noise``: relative distance error and bearing error, standard
deviations) is drawn from a generator seeded with ``seed``, so a run can be repeated. Bodies that
come closer than twice ``Limits.radius`` are counted as collisions (detected, not resolved).
Code that must act on every step (the simulated AIBO's dead-man timer, its WorldState push)
registers with :meth:`KinematicWorld.on_step`.

The world steps at ``rate`` Hz only while something changes (a robot of this process moves or
turns its head, or a step hook is registered); otherwise it sleeps until a command or a ghost's
new pose wakes it, with a heartbeat step every ``heartbeat`` seconds, so an idle agent stays
idle. Its clock reads the time elapsed since the last step too, so time never stalls.
"""

from __future__ import annotations

import asyncio
import math
import random
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import msgspec

from .driver import DriverBase, Reading, Sighting
from .seam import Built, DriverContext, DriverPlugin

__all__ = ["DRIVER", "KinematicDriver", "KinematicOptions", "KinematicWorld", "Limits"]


@dataclass(frozen=True)
class Limits:
    """Motion and perception limits (AIBO ERS-7 defaults).

    The walk's are Tekkotsu's for an ERS-7 under its default walk file (walk.prm), not the walk
    engine's built-in fallback (180/140 mm/s, 1.8 rad/s, used only when no file loads), so a
    kinematic robot walks as fast as a simulated AIBO (``bite.robots.aibo.SPEEDS``).
    """

    forward: float = 160.0  # mm/s
    reverse: float = 156.0  # mm/s, walking backward
    strafe: float = 103.0  # mm/s
    turn: float = 2.03  # rad/s
    head_speed: float = 3.0  # rad/s
    pan: float = 1.6  # rad either side
    fov: float = math.radians(56.9)  # full horizontal field of view
    sight: float = 4000.0  # mm
    radius: float = 120.0  # mm: half an AIBO's body, for collisions


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


def _clamp(v: float, lim: float) -> float:
    if math.isnan(v):
        return 0.0
    return max(-lim, min(lim, v))


@dataclass
class _Body:
    x: float
    y: float
    heading: float
    ghost: bool = False
    cmd: tuple[float, float, float] = (0.0, 0.0, 0.0)
    pan: float = 0.0
    pan_cmd: float = 0.0
    tilt: float = 0.0
    driver: KinematicDriver | None = None
    path: list[tuple[float, float]] = field(default_factory=list)


class _SimClock:
    def __init__(self, world: KinematicWorld) -> None:
        self._world = world

    def now(self) -> float:
        return self._world.now()

    async def sleep(self, seconds: float) -> None:
        await asyncio.sleep(max(0.0, seconds) / self._world.speed)


class KinematicWorld:
    """Robots on a plane, stepped at ``rate`` Hz of real time."""

    def __init__(
        self,
        *,
        speed: float = 1.0,
        rate: float | None = None,
        limits: Limits | None = None,
        noise: tuple[float, float] = (0.0, 0.0),
        seed: int = 0,
        heartbeat: float = 1.0,
    ) -> None:
        if speed <= 0:
            raise ValueError("speed must be positive")
        self.speed = speed
        self.rate = rate if rate is not None else min(200.0, 50.0 * max(1.0, speed))  # steps per real second
        self.limits = limits or Limits()
        self.noise = noise
        self.rng = random.Random(seed)
        self.t = 0.0
        self.bodies: dict[str, _Body] = {}
        self.clock = _SimClock(self)
        self.collisions = 0
        self._touching: set[tuple[str, str]] = set()
        self._hooks: list[Callable[[float], None]] = []
        self.heartbeat = heartbeat
        self.steps = 0
        self._wake = asyncio.Event()
        self._idle = False  # the ticker sleeps until woken
        self._last_real: float | None = None  # time.monotonic() of the last step, once running

    def now(self) -> float:
        """World time: the last step's, plus what has elapsed since (scaled by ``speed``)."""
        if self._last_real is None:
            return self.t
        return self.t + (time.monotonic() - self._last_real) * self.speed

    def _active(self) -> bool:
        if self._hooks:
            return True
        for b in self.bodies.values():
            if not b.ghost and b.driver is not None and (b.cmd != (0.0, 0.0, 0.0) or abs(b.pan_cmd - b.pan) > 1e-9):
                return True
        return False

    def poke(self) -> None:
        """Something is about to change: bring an idle world's clock up to now (so the change is
        integrated from now on, not since the last step) and wake its ticker, which steps once
        for every poke made meanwhile. Idle, nothing moved since the last step, so only the
        clock needs bringing up: no readings, no collisions (a burst of pokes from a hundred
        robots of one process makes one step, not a hundred)."""
        if self._idle and self._last_real is not None:
            now = time.monotonic()
            self.t += (now - self._last_real) * self.speed
            self._last_real = now
        self._wake.set()

    def _tick(self) -> None:
        now = time.monotonic()
        assert self._last_real is not None
        self.step((now - self._last_real) * self.speed)
        self._last_real = now

    def on_step(self, hook: Callable[[float], None]) -> None:
        """Call ``hook(t)`` after every step (t in world seconds)."""
        self._hooks.append(hook)

    def body(self, robot: str, x: float = 0.0, y: float = 0.0, heading: float = 0.0) -> _Body:
        """The body of ``robot``, created at a pose if new (for simulators driving it directly)."""
        b = self.bodies.get(robot)
        if b is None:
            b = self.bodies[robot] = _Body(x, y, heading)
        return b

    def sightings(self, robot: str) -> tuple[Sighting, ...]:
        """What ``robot``'s camera would show now: teammates in view, with noise."""
        return self._reading(robot, self.bodies[robot]).seen

    def add(self, robot: str, x: float, y: float, heading: float) -> KinematicDriver:
        """A robot of this process at a pose (mm, mm, rad); returns its driver."""
        body = self.bodies.setdefault(robot, _Body(x, y, heading))
        body.ghost = False
        body.x, body.y, body.heading = x, y, heading
        body.driver = KinematicDriver(self, robot)
        return body.driver

    def place(self, robot: str, x: float, y: float, heading: float) -> None:
        """Move a ghost (a teammate simulated elsewhere) to its reported pose."""
        body = self.bodies.get(robot)
        if body is None:
            self.bodies[robot] = _Body(x, y, heading, ghost=True)
        elif body.ghost and (body.x, body.y, body.heading) != (x, y, heading):
            self.poke()
            body.x, body.y, body.heading = x, y, heading

    def pose(self, robot: str) -> tuple[float, float, float]:
        """Ground truth pose of ``robot``."""
        b = self.bodies[robot]
        return b.x, b.y, b.heading

    def step(self, dt: float) -> None:
        """Advance the world by ``dt`` seconds of world time and hand out readings."""
        self.steps += 1
        self.t += dt
        lim = self.limits
        for body in self.bodies.values():
            if body.ghost:
                continue
            f, s, w = body.cmd
            c, sn = math.cos(body.heading), math.sin(body.heading)
            body.x += (f * c - s * sn) * dt
            body.y += (f * sn + s * c) * dt
            body.heading = _wrap(body.heading + w * dt)
            delta = body.pan_cmd - body.pan
            body.pan += max(-lim.head_speed * dt, min(lim.head_speed * dt, delta))
            if not body.path or math.dist(body.path[-1], (body.x, body.y)) > 20:
                body.path.append((body.x, body.y))
        self._collide()
        for name, body in self.bodies.items():
            if body.driver is not None:
                body.driver._publish(self._reading(name, body))
        for hook in list(self._hooks):
            hook(self.t)

    def _collide(self) -> None:
        names = sorted(self.bodies)
        touching = set()
        near = 2 * self.limits.radius
        for i, a in enumerate(names):
            ba = self.bodies[a]
            for b in names[i + 1 :]:
                bb = self.bodies[b]
                dx, dy = ba.x - bb.x, ba.y - bb.y
                if abs(dx) < near and abs(dy) < near and math.hypot(dx, dy) < near:  # most pairs: the first test
                    touching.add((a, b))
        self.collisions += len(touching - self._touching)
        self._touching = touching

    def _reading(self, name: str, body: _Body) -> Reading:
        seen = []
        half = self.limits.fov / 2
        sight = self.limits.sight
        for other, ob in self.bodies.items():
            dx, dy = ob.x - body.x, ob.y - body.y
            if other == name or abs(dx) > sight or abs(dy) > sight:  # out of sight: the bearing is not needed
                continue
            dist = math.hypot(dx, dy)
            rel = _wrap(math.atan2(dy, dx) - body.heading)
            if dist <= self.limits.sight and abs(_wrap(rel - body.pan)) <= half:
                sd, sb = self.noise
                if sd or sb:
                    dist *= 1.0 + self.rng.gauss(0.0, sd)
                    rel = _wrap(rel + self.rng.gauss(0.0, sb))
                seen.append(Sighting(other, dist, rel))
        return Reading(self.t, body.x, body.y, body.heading, body.pan, body.tilt, tuple(seen))

    async def run(self) -> None:
        """Step at ``rate`` Hz while something changes, else on a wake-up or the heartbeat
        (cancel to stop); the first step happens at once."""
        period = 1.0 / self.rate
        self._last_real = time.monotonic()
        self.step(0.0)
        try:
            while True:
                if self._active():
                    await asyncio.sleep(period)
                else:
                    self._wake.clear()
                    self._idle = True
                    try:
                        async with asyncio.timeout(self.heartbeat):
                            await self._wake.wait()
                    except TimeoutError:
                        pass
                    finally:
                        self._idle = False
                self._tick()
        finally:
            self._last_real = None


class KinematicDriver(DriverBase):
    """The driver of one robot in a :class:`KinematicWorld`."""

    capabilities = frozenset({"head", "odometry", "sim_truth"})

    def __init__(self, world: KinematicWorld, robot: str) -> None:
        self.robot = robot
        self._world = world
        self._latest = Reading(world.t, *world.pose(robot))
        self._fresh = asyncio.Event()
        self.commands = 0

    @property
    def clock(self) -> _SimClock:
        """The world's clock (scaled by its speed)."""
        return self._world.clock

    @property
    def _body(self) -> _Body:
        return self._world.bodies[self.robot]

    async def start(self) -> None:
        self.stop()

    async def close(self) -> None:
        self.stop()

    def walk(self, forward: float, strafe: float, turn: float) -> None:
        self._world.poke()
        lim = self._world.limits
        ahead = 0.0 if math.isnan(forward) else max(-lim.reverse, min(lim.forward, forward))
        self._body.cmd = (ahead, _clamp(strafe, lim.strafe), _clamp(turn, lim.turn))
        self.commands += 1

    def head(self, pan: float, tilt: float = 0.0) -> None:
        self._world.poke()
        self._body.pan_cmd = _clamp(pan, self._world.limits.pan)
        self._body.tilt = _clamp(tilt, 1.0)
        self.commands += 1

    def figures(self, wall_s: float) -> dict[str, float]:
        """A kinematic robot has no figures of its own."""
        return {}

    def stop(self) -> None:
        body = self._body
        if body.cmd != (0.0, 0.0, 0.0):  # a robot standing still already changes nothing
            self._world.poke()
            body.cmd = (0.0, 0.0, 0.0)

    @property
    def latest(self) -> Reading:
        return self._latest

    async def next_reading(self) -> Reading:
        self._fresh.clear()
        await self._fresh.wait()
        return self._latest

    def _publish(self, reading: Reading) -> None:
        self._latest = reading
        self._fresh.set()


class KinematicOptions(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """A simulated kinematic robot: nothing to set (its limits are an ERS-7's)."""


def build(options: KinematicOptions, ctx: DriverContext) -> Built:
    """A robot in the team's shared world when there is one; otherwise in a world of this agent's
    own, where the teammates stand at their start poses until their published states move them."""
    if ctx.world is not None:  # the team's shared world: the team ticks it
        return Built(ctx.world.add(ctx.robot, *ctx.pose))
    own = KinematicWorld(speed=ctx.speed)
    for other, pose in ctx.poses.items():
        own.place(other, *pose)
    return Built(own.add(ctx.robot, *ctx.pose), [own.run], own)


DRIVER = DriverPlugin(
    name="kinematic",
    options=KinematicOptions,
    build=build,
    summary="a simulated kinematic robot with an ERS-7's limits and a pannable head (in bite's own 2D world)",
)
