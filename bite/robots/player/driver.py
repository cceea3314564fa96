"""The Player driver: one robot of a Player 3.x server (a Stage pioneer, or real hardware).

What bite asks of a robot maps onto Player's devices at ``host:port``:

* ``position2d:INDEX`` (required): velocity commands (CMD_VEL), odometry (DATA_STATE), the
  body's footprint (GET_GEOM) and motor power (MOTOR_POWER, switched on at start).
* ``fiducial`` (teammates seen): a fiducial id is a robot: robot *i* of the team (spec order)
  carries id *i* + 1, unless its spec attributes give ``fiducial: N``. A fiducial's position in the
  robot's frame becomes a :class:`~bite.robots.Sighting` (distance in mm, bearing in rad).
* ``laser`` or ``ranger`` (obstacles): the nearest return's range and bearing go into
  ``Reading.sensors`` as ``obstacle_mm`` and ``obstacle_bearing``.
* ``blobfinder`` (optional): the number of colour blobs in view, as ``blobs``.
* ``stall`` in ``Reading.sensors`` is 1.0 while the robot is stalled (Stage: it bumped into
  something and does not move while its command would push it further in).

Each sensor is named ``kind[:index]`` in the options (the index defaults to ``index``); a sensor
asked for that the server lacks is refused at start, naming the device, host and port.

Units: bite speaks mm, mm/s and rad; Player speaks m, m/s and rad. The robot's clock is the
server's: message timestamps are simulated time under Stage, so ``--speed`` works. A pioneer is
differential-drive and cannot strafe: with ``steer_strafe`` (the default) a sideways command turns
the robot toward where it should go instead (an equal forward speed is kept).

Data comes in PULL mode by default (one REQ_DATA per round and its SYNCH, as Player's C client
does); PUSH is an option. When the connection drops (the server stops or restarts), the driver
keeps trying to reconnect for ``reconnect`` seconds, resubscribes and resends the last command;
past that, :meth:`PlayerDriver.next_reading` raises :class:`~bite.errors.RobotUnavailable`, and
the agent reports its robot lost.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Literal

import msgspec
import structlog

from ...errors import ConfigError, RobotUnavailable, WireError
from ..driver import DriverBase, Reading, Sighting
from . import xdr
from .client import PlayerClient, PlayerError
from .xdr import Header, Interf

__all__ = ["PlayerClock", "PlayerDriver", "PlayerOptions", "PlayerStats", "sensor_address"]

_log = structlog.get_logger("bite.player")

MAX_FORWARD = 500.0  # mm/s: the pioneer's limit in Stage (it clamps there)
MAX_TURN = math.pi / 2  # rad/s
SENSOR_KINDS = {
    "laser": Interf.LASER,
    "ranger": Interf.RANGER,
    "fiducial": Interf.FIDUCIAL,
    "blobfinder": Interf.BLOBFINDER,
}


class PlayerOptions(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """The Player driver's options (``driver: {kind: player, ...}`` in a spec, or bite-agent flags)."""

    host: str = "127.0.0.1"
    port: int = 6665
    index: int = 0  # the position2d device's index (with every robot on one port, robot i's)
    sensors: tuple[str, ...] = ("fiducial", "laser")  # kind[:index]; kinds: laser, ranger, fiducial, blobfinder
    mode: Literal["pull", "push"] = "pull"
    timeout: float = 2.0  # s: connecting, and each request (a device Player lacks never answers)
    reconnect: float = 5.0  # s of trying to reconnect after a loss before the robot counts as lost
    steer_strafe: bool = True  # a differential drive turns toward a sideways command


def sensor_address(name: str, index: int) -> tuple[int, int]:
    """(interface code, index) of a sensor named ``kind[:index]``; ConfigError naming the bad part."""
    kind, _, idx = name.partition(":")
    if kind not in SENSOR_KINDS:
        raise ConfigError(f"$.driver.sensors: unknown sensor {name!r} (known: {', '.join(sorted(SENSOR_KINDS))})")
    try:
        return SENSOR_KINDS[kind], int(idx) if idx else index
    except ValueError:
        raise ConfigError(f"$.driver.sensors: {name!r}: the index after ':' must be a number") from None


@dataclass
class PlayerStats:
    """The driver's figures."""

    readings: int = 0
    commands: int = 0
    reconnects: int = 0
    bad_frames: int = 0
    started_in: float = 0.0  # s from start() to the first reading


class PlayerClock:
    """The robot's time: the latest message timestamp (simulated seconds under Stage), advanced
    between messages at the rate the timestamps have been seen to advance.

    A server that restarts begins again at 0: the clock adds an offset, so it never runs back.
    """

    def __init__(self, rate: float = 1.0) -> None:
        self.rate = rate  # robot seconds per wall second, estimated from the timestamps
        self._base: float | None = None  # robot time at the last stamp
        self._wall = time.monotonic()
        self._offset = 0.0
        self._last_raw: float | None = None
        self._anchor: tuple[float, float] | None = None  # (wall, robot) a few seconds back, for the rate
        self._tick = asyncio.Event()
        self._shown = 0.0

    def stamp(self, raw: float) -> float:
        """A message timestamp arrived; returns it on this clock."""
        wall = time.monotonic()
        if self._last_raw is not None and raw < self._last_raw - 1e-6:  # the server restarted
            self._offset = self.now() - raw
        self._last_raw = raw
        t = raw + self._offset
        if self._anchor is None:
            self._anchor = (wall, t)
        elif wall - self._anchor[0] >= 1.0:
            dw, dt = wall - self._anchor[0], t - self._anchor[1]
            if dt > 0:
                self.rate = dt / dw
            self._anchor = (wall, t)
        self._base, self._wall = t, wall
        self._tick.set()
        self._tick = asyncio.Event()
        return t

    def now(self) -> float:
        if self._base is None:
            return self._shown
        t = self._base + (time.monotonic() - self._wall) * self.rate
        self._shown = max(self._shown, t)
        return self._shown

    async def sleep(self, seconds: float) -> None:
        """Wait ``seconds`` of robot time: woken by each new timestamp, and by the wall clock
        (at the estimated rate) when the server is quiet."""
        end = self.now() + max(0.0, seconds)
        while (left := end - self.now()) > 0:
            with contextlib.suppress(TimeoutError):
                async with asyncio.timeout(left / max(self.rate, 1e-3)):
                    await self._tick.wait()


class PlayerDriver(DriverBase):
    """One robot on a Player server; an async context manager (``async with driver:``)."""

    def __init__(
        self,
        robot: str,
        options: PlayerOptions,
        *,
        fiducials: Mapping[int, str] | None = None,
        speed: float = 1.0,
    ) -> None:
        self.robot = robot
        self.options = options
        self.fiducials = dict(fiducials or {})  # fiducial id -> robot
        self.clock = PlayerClock(speed)
        self.stats = PlayerStats()
        self.client: PlayerClient | None = None
        self.geometry: xdr.Position2dGeom | None = None
        self.driver_name = ""
        self._sensors = [(name, *sensor_address(name, options.index)) for name in options.sensors]
        self.capabilities = frozenset(
            {"odometry"}
            | {"laser" for n, i, _ in self._sensors if i in (Interf.LASER, Interf.RANGER)}
            | {"fiducial" for n, i, _ in self._sensors if i == Interf.FIDUCIAL}
            | {"camera" for n, i, _ in self._sensors if i == Interf.BLOBFINDER}
        )
        self._latest = Reading(0.0, 0.0, 0.0, 0.0)
        self._fresh = asyncio.Event()
        self._cmd = (0.0, 0.0, 0.0)
        self._seen: tuple[Sighting, ...] = ()
        self._sensor_values: dict[str, float] = {}
        self._pose: xdr.Position2dData | None = None
        self._pose_t = 0.0
        self._lost: RobotUnavailable | None = None
        self._tg: asyncio.TaskGroup | None = None
        self._task: asyncio.Task[None] | None = None
        self._closing = False

    @property
    def where(self) -> str:
        return f"{self.options.host}:{self.options.port}"

    # -- lifecycle ------------------------------------------------------------------------------

    async def start(self) -> None:
        """Connect, subscribe every device, switch the motors on and wait for the first reading
        (each step bounded by ``timeout``). RobotUnavailable when the server cannot be reached
        or sends no odometry; PlayerError naming a device the server lacks, with host and port."""
        t0 = time.monotonic()
        try:
            await self._open()
        except (OSError, TimeoutError) as exc:
            raise RobotUnavailable(f"Player robot {self.robot} at {self.where}: cannot connect ({exc})") from None
        self._tg = asyncio.TaskGroup()
        await self._tg.__aenter__()  # exited in close(): the data loop lives in it
        self._task = self._tg.create_task(self._run(), name=f"player:{self.robot}")
        try:
            async with asyncio.timeout(self.options.timeout):
                while self.stats.readings == 0 and self._lost is None:
                    self._fresh.clear()
                    await self._fresh.wait()
        except TimeoutError:
            await self.close()
            raise RobotUnavailable(
                f"Player robot {self.robot} at {self.where}: no odometry within {self.options.timeout:g} s"
            ) from None
        if self._lost is not None:
            await self.close()
            raise self._lost
        self.stats.started_in = time.monotonic() - t0

    async def _open(self) -> None:
        """One connection, set up: data mode, devices, geometry, motors; the last command resent."""
        o = self.options
        client = PlayerClient(o.host, o.port, timeout=o.timeout, on_data=self._on_data)
        await client.connect()
        try:
            await client.datamode(xdr.DATAMODE_PULL if o.mode == "pull" else xdr.DATAMODE_PUSH)
            if o.mode == "push":  # keep the newest of each message, not a backlog the agent would walk through
                await client.replace_rule()
            listed = {(d.interf, d.index) for d in await client.devices()}
            wanted = [("position2d", Interf.POSITION2D, o.index), *self._sensors]
            missing = [f"{name.partition(':')[0]}:{idx}" for name, interf, idx in wanted if (interf, idx) not in listed]
            if missing:
                have = ", ".join(sorted(f"{Interf.name(i)}:{k}" for i, k in listed)) or "none"
                raise PlayerError(f"Player server at {self.where} has no {', '.join(missing)} (it has: {have})")
            self.driver_name = await client.subscribe(Interf.POSITION2D, o.index)
            for _name, interf, idx in self._sensors:
                await client.subscribe(interf, idx)
            with contextlib.suppress(PlayerError, WireError):  # a driver may refuse geometry
                self.geometry = xdr.decode_geom(
                    await client.request(Interf.POSITION2D, o.index, xdr.POSITION2D_REQ_GET_GEOM)
                )
            with contextlib.suppress(PlayerError):  # Stage ignores motor power (and says so)
                await client.request(Interf.POSITION2D, o.index, xdr.POSITION2D_REQ_MOTOR_POWER, xdr.encode_u32(1))
        except BaseException:
            await client.close()
            raise
        self.client = client
        self._send_cmd()

    async def close(self) -> None:
        """Stop the robot and close the connection (bounded)."""
        self._closing = True
        self._cmd = (0.0, 0.0, 0.0)
        self._send_cmd()
        if self._task is not None:
            self._task.cancel()
        if self._tg is not None:
            tg, self._tg = self._tg, None
            with contextlib.suppress(BaseExceptionGroup, asyncio.CancelledError):
                await tg.__aexit__(None, None, None)
        self._task = None
        if self.client is not None:
            client, self.client = self.client, None
            await client.drain(0.5)  # the stop command goes out before the connection closes
            await client.close()

    async def _run(self) -> None:
        """Read rounds while connected; reconnect after a loss, or give the robot up."""
        while not self._closing:
            client = self.client
            if client is not None and not client.closed.is_set():
                try:
                    if self.options.mode == "pull":
                        await client.pull()
                        self._publish()  # one reading per round, with everything the round brought
                    else:
                        await client.closed.wait()
                    continue
                except (ConnectionError, PlayerError) as exc:
                    _log.warning("player_link_lost", robot=self.robot, where=self.where, error=str(exc))
            if client is not None:
                self.stats.bad_frames += client.stats.bad
                await client.close()
                self.client = None
            if not await self._reconnect():
                return

    async def _reconnect(self) -> bool:
        deadline = time.monotonic() + self.options.reconnect
        delay = 0.05
        last = ""
        while time.monotonic() < deadline and not self._closing:
            try:
                await self._open()
            except (OSError, TimeoutError, PlayerError) as exc:
                last = str(exc)
                await asyncio.sleep(min(delay, max(0.0, deadline - time.monotonic())))
                delay = min(0.5, delay * 2)
                continue
            self.stats.reconnects += 1
            _log.info("player_reconnected", robot=self.robot, where=self.where)
            return True
        self._lost = RobotUnavailable(
            f"Player robot {self.robot} at {self.where}: connection lost and not back within"
            f" {self.options.reconnect:g} s ({last or 'closed'})"
        )
        self._fresh.set()
        return False

    # -- data -----------------------------------------------------------------------------------

    def _on_data(self, head: Header, body: bytes) -> None:
        if head.interf == Interf.POSITION2D and head.index == self.options.index:
            if head.subtype != xdr.POSITION2D_DATA_STATE:
                return
            self._pose = xdr.decode_position2d(body)
            self._pose_t = self.clock.stamp(head.timestamp)
            if self.options.mode == "push":
                self._publish()
        elif head.interf == Interf.FIDUCIAL and head.subtype == xdr.FIDUCIAL_DATA_SCAN:
            self._seen = tuple(
                Sighting(who, 1000.0 * math.hypot(f.x, f.y), math.atan2(f.y, f.x))
                for f in xdr.decode_fiducials(body)
                if (who := self.fiducials.get(f.id)) is not None and who != self.robot
            )
        elif head.interf == Interf.LASER and head.subtype == xdr.LASER_DATA_SCAN:
            scan = xdr.decode_laser(body)
            self._nearest(scan.ranges, scan.min_angle, scan.resolution, scan.max_range)
        elif head.interf == Interf.RANGER and head.subtype == xdr.RANGER_DATA_RANGE:
            ranges = xdr.decode_ranges(body)
            n = len(ranges)
            self._nearest(ranges, -math.pi / 2, math.pi / max(1, n - 1), math.inf)  # a 180° scan assumed
        elif head.interf == Interf.BLOBFINDER and head.subtype == xdr.BLOBFINDER_DATA_BLOBS:
            self._sensor_values["blobs"] = float(len(xdr.decode_blobs(body)))

    def _nearest(self, ranges: Sequence[float], start: float, step: float, max_range: float) -> None:
        best = min(((r, i) for i, r in enumerate(ranges) if 0.0 < r < max_range), default=None)
        if best is None:
            self._sensor_values.pop("obstacle_mm", None)
            self._sensor_values.pop("obstacle_bearing", None)
            return
        r, i = best
        self._sensor_values["obstacle_mm"] = round(1000.0 * r, 1)
        self._sensor_values["obstacle_bearing"] = start + i * step

    def _publish(self) -> None:
        p = self._pose
        if p is None:
            return
        self._latest = Reading(
            self._pose_t,
            1000.0 * p.px,
            1000.0 * p.py,
            p.pa,
            seen=self._seen,
            sensors={**self._sensor_values, "stall": 1.0 if p.stall else 0.0},
        )
        self.stats.readings += 1
        self._fresh.set()

    # -- the driver interface -------------------------------------------------------------------

    def walk(self, forward: float, strafe: float, turn: float) -> None:
        """Body velocities in mm/s and rad/s, clamped to a pioneer's limits; without strafing,
        a sideways command is steered toward (turn += atan2(strafe, |forward|))."""
        f, s, w = (0.0 if math.isnan(v) else v for v in (forward, strafe, turn))
        if self.options.steer_strafe:
            if abs(f) > 1.0:
                w += math.atan2(s, abs(f))
            s = 0.0
        self._cmd = (max(-MAX_FORWARD, min(MAX_FORWARD, f)), s, max(-MAX_TURN, min(MAX_TURN, w)))
        self.stats.commands += 1
        self._send_cmd()

    def head(self, pan: float, tilt: float = 0.0) -> None:
        """A pioneer has no head: nothing to move (``capabilities`` has no "head")."""

    def stop(self) -> None:
        self._cmd = (0.0, 0.0, 0.0)
        self._send_cmd()

    def _send_cmd(self) -> None:
        if self.client is None:
            return
        f, s, w = self._cmd
        with contextlib.suppress(ConnectionError):
            self.client.command(
                Interf.POSITION2D,
                self.options.index,
                xdr.POSITION2D_CMD_VEL,
                xdr.encode_cmd_vel(f / 1000.0, s / 1000.0, w),
            )

    @property
    def latest(self) -> Reading:
        return self._latest

    async def next_reading(self) -> Reading:
        """The next reading (one per Player round); RobotUnavailable once the robot is lost."""
        if self._lost is not None:
            raise self._lost
        self._fresh.clear()
        await self._fresh.wait()
        if self._lost is not None:
            raise self._lost
        return self._latest

    def figures(self, wall_s: float) -> dict[str, float]:
        """Readings per wall second, reconnections, frames dropped, start time."""
        bad = self.stats.bad_frames + (self.client.stats.bad if self.client else 0)
        return {
            "player_readings_per_s": round(self.stats.readings / wall_s, 2) if wall_s > 0 else 0.0,
            "player_reconnects": float(self.stats.reconnects),
            "player_bad_frames": float(bad),
            "player_start_s": round(self.stats.started_in, 4),
        }
