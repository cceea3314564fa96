"""Watching the teammates: who finished, who vanished, whether they committed what we did.

A teammate that vanishes without saying it is done is noticed by liveliness at once when its
process dies, or after the lease (``BusConfig.lease_ms``, 2 s by default) when it freezes or is
cut off. After a grace of ``LOSS_GRACE`` (its final "done" state may still be on the way) the
kernel re-runs the nearest allocation among the survivors (``on_member_lost: reallocate``, the
default), the mission goes on with a warning (``continue``), or it aborts with
:class:`~bite.errors.PeerLostError` (``abort``).

Losing the router is told apart: the bus says when this client lost its router (``Bus.cut_off``;
it keeps the membership as it was meanwhile), and losing every teammate at once means the same in
peer mode: it is this robot that is cut off (the router went down, its own link broke, or it was
paused past the lease), so no teammate is blamed. The watch
waits up to ``router_outage`` seconds for the team to come back (zenoh reconnects the session and
the tokens reappear) and goes on if it does; otherwise the mission fails with an error that names
this robot and the router.

A robot that was itself out of reach long enough to be dropped must not act on what it knew
before: its teammates have aborted, or gone on and re-allocated without it. It learns so two
ways, and stops with :class:`~bite.errors.DroppedError`, whose message names this robot:

- its own clock jumped by more than the lease (the process was stopped, e.g. SIGSTOP, or
  starved: ``clock()`` ticks once a second and notices the gap), and then zenoh closed its link
  to the router (``Bus.on_link_lost``: the router had dropped its session; zenoh may reconnect
  within milliseconds, so this does not wait for tokens to vanish) or a teammate's token vanished
  before that teammate said it ended (its ``end`` mark): it stops at once, before it acts on what
  it knew. Teammates that finish while this robot's loop stalls (agents sharing one loop) are no
  such sign;
- a teammate's state lists it among the robots that teammate dropped (``RobotState.dropped``;
  a teammate publishes its state as soon as a robot it dropped comes back), as after a cut link
  that healed.

A pause shorter than the lease is invisible to membership and changes nothing. A ride-through
ends by forgetting the losses the outage caused, never what it told about this robot: a
teammate's "dropped" that came during the outage stops it once the team is back.

One membership view per mission: a teammate dropped (``reallocate`` or ``continue``) is excluded
from the bus's membership for the rest of the mission (:meth:`~bite.bus.Membership.exclude`): its
returning token never counts it alive again, for an allocation or any wait, and what it sends is
ignored. A teammate's state that lists a robot this one has not dropped makes this one drop it
too, by its own policy, so the survivors keep one view of who is in the team.

What every robot must know of every other rides on its *marks* (liveliness tokens whose key
says it, :meth:`~bite.bus.Bus.mark`), not on its states, which reach only the members of the
subteam it works in: which spec it runs (``spec``: compared at join, so the states of a team that
grows need not reach everyone), and how it ended (``end``: a teammate whose token then vanishes
finished, it was not lost).

Splits: every member of a decision instance sends what it committed to the next member in a ring
of the instance's members (:func:`~bite.agent.telemetry.next_in_ring`; a robot's commits of the
last 0.1 s go in one message), and
every state message a teammate publishes, for the subteam it works in, carries its latest commits
(decision instance -> result). Whenever this robot and a teammate have both committed an instance, the results are
compared (except with a teammate this robot dropped: it decided without the team, and stops once
it learns it was dropped); a difference is a split, logged (``split_detected``, naming the instance and both
results) and kept for the report, whose mission then fails unless the spec says
``on_split: warn``.
"""

from __future__ import annotations

import asyncio
import contextlib
import hashlib
import math
import time
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any

import msgspec
import structlog

from ..bus import Bus, Commits, RobotState
from ..errors import DroppedError, DuplicateRobotError, PeerLostError, SpecMismatchError

if TYPE_CHECKING:
    from ..spec import Team

__all__ = [
    "END",
    "LOSS_GRACE",
    "SPEC",
    "TeamWatch",
    "describe_mismatch",
    "describe_split",
    "find_splits",
    "read_spec_mark",
    "spec_fingerprint",
    "spec_mark",
]

SPEC = "spec"  # the mark (a liveliness token, bite.bus.Bus.mark) that says which spec a robot runs
END = "end"  # the mark that says how a robot's mission ended (done, failed, stopped)


def spec_fingerprint(team: Team, lease_ms: int) -> dict[str, str]:
    """A short digest of each part of the spec and configuration the team must share.

    Robots, behaviors (with the start), subteams, facts, settings, the chosen configuration (its
    name and binding) and the lease: teammates that differ in any of them would decide apart.
    Keys are sorted before hashing, so the order of a YAML mapping changes nothing.
    """
    spec = team.spec
    chosen = team.configuration
    parts: dict[str, object] = {
        "robots": spec.robots,
        "behaviors": [spec.start, spec.behaviors],
        "subteams": spec.subteams,
        "facts": spec.facts,
        "settings": spec.settings,
        "configuration": [chosen, spec.configurations.get(chosen) if chosen else None],
        "lease_ms": lease_ms,
    }
    return {
        name: hashlib.sha256(msgspec.json.encode(part, order="sorted")).hexdigest()[:12] for name, part in parts.items()
    }


def spec_mark(fingerprint: dict[str, str]) -> str:
    """A fingerprint as one key chunk: ``behaviors=1a2b...+robots=...`` (parts in order)."""
    return "+".join(f"{name}={digest}" for name, digest in sorted(fingerprint.items()))


def read_spec_mark(value: str) -> dict[str, str]:
    """The fingerprint a ``spec`` mark carries (:func:`spec_mark`); parts without ``=`` are skipped."""
    out = {}
    for part in value.split("+"):
        name, eq, digest = part.partition("=")
        if eq:
            out[name] = digest
    return out


def describe_mismatch(me: str, mine: dict[str, str], other: str, theirs: dict[str, str]) -> str:
    """What differs between two robots' fingerprints, in words."""
    differ = sorted(k for k in mine.keys() | theirs.keys() if mine.get(k) != theirs.get(k))
    parts = ", ".join(f"{k} ({me}: {mine.get(k, '-')}, {other}: {theirs.get(k, '-')})" for k in differ)
    return (
        f"robot {me!r} (this one) and robot {other!r} run different specs or configurations: {parts} "
        "differ; every robot of a team must run the same spec file, configuration and lease"
    )


def describe_split(instance: str, seen: dict[str, str]) -> str:
    """``instance: a=x, b=y`` (robots in order)."""
    return f"{instance}: " + ", ".join(f"{r}={v}" for r, v in sorted(seen.items()))


def find_splits(commits: dict[str, dict[str, str]]) -> list[str]:
    """The splits among robots' commits (robot -> instance -> result), described."""
    by_instance: dict[str, dict[str, str]] = {}
    for robot, mine in commits.items():
        for instance, result in mine.items():
            by_instance.setdefault(instance, {})[robot] = result
    return [describe_split(i, seen) for i, seen in by_instance.items() if len(set(seen.values())) > 1]


LOSS_GRACE = 0.5
_DUPLICATE = "\0duplicate"  # queued to wake the watch
_DROPPED = "\0dropped"  # a teammate says it dropped this robot
_CUT = "\0cut"  # the bus lost its router
_STOPPED = "\0stopped"  # tokens vanished right after this robot's clock jumped past the lease
_STALLED = "\0stalled"  # the team waits on a robot that is gone
_MISMATCH = "\0mismatch"  # a teammate's spec digest differs from this robot's
_ADOPT = "\0adopt:"  # a teammate dropped another robot: "<_ADOPT><robot>\0<teammate>"
_MARKERS = (_DUPLICATE, _DROPPED, _STOPPED, _MISMATCH, _STALLED)  # what a ride-through must not drain
MOVED_MM = 50.0  # a member that moved less than this since the last look stood still
TICK = 1.0  # seconds between the clock's readings
MAX_KEPT = 4096  # instances remembered for comparison
FINAL = ("done", "failed", "stopped")

_log = structlog.get_logger("bite.agent")


_Seen = tuple[tuple[str, ...], tuple[float, float]]  # a member's stack and (x, y)


def _moved(mark: Sequence[_Seen], team: Sequence[_Seen]) -> bool:
    """True when the team's stacks changed, or some member moved ``MOVED_MM``, since ``mark``."""
    if len(mark) != len(team):
        return True
    for (s0, (x0, y0)), (s1, (x1, y1)) in zip(mark, team, strict=True):
        if s0 != s1 or math.hypot(x1 - x0, y1 - y0) > MOVED_MM:
            return True
    return False


class TeamWatch:
    """Turns a teammate's disappearance into an abort (or a warning), after a short grace."""

    def __init__(
        self,
        robot: str,
        team: Sequence[str],
        bus: Bus,
        *,
        policy: str = "abort",
        where: Callable[[], str] = lambda: "-",
        on_lost: Callable[[str], object] | None = None,
        outage: float = 10.0,
        lease: float = 2.0,
        on_rejoin: Callable[[str], object] | None = None,
        fingerprint: dict[str, str] | None = None,
        stall: float = 0.0,
        stack: Callable[[], Sequence[str]] = tuple,
        pose: Callable[[], tuple[float, float]] | None = None,
    ) -> None:
        self.stall = stall  # seconds a team waiting on a lost robot may stand still (0: never judged)
        self._stack = stack  # this robot's stack, outermost first
        self._pose = pose  # this robot's (x, y) in mm
        self.states: dict[str, _Seen] = {}  # teammate -> its stack and (x, y), from its states
        self._held: dict[str, tuple[str, ...]] = {}  # lost teammate -> its last stack (what it held)
        self._mark: tuple[_Seen, ...] = ()  # the team as it stood when it last moved
        self._moved_at = 0.0
        self.stalled: str | None = None  # why the team cannot go on, once judged
        self.fingerprint = fingerprint or {}  # this robot's spec digest (spec_fingerprint)
        self.fingerprints: dict[str, dict[str, str]] = {}  # teammate -> the digest its states carry
        self.mismatch: str | None = None  # how a teammate's spec differs, once seen
        self.heard_spec = asyncio.Event()  # a teammate's digest came in (the join waits on it)
        self.on_lost = on_lost
        self.on_rejoin = on_rejoin  # a robot this one dropped came back (publish the state: it must learn)
        self.lease = lease
        self.dropped: set[str] = set()  # teammates given up on (lost before they were done)
        self._adopting: set[str] = set()  # teammates' drops queued, not yet taken up
        self.dropped_by: str | None = None  # a teammate that says it dropped this robot
        self.stopped_s = 0.0  # the longest this robot's own clock jumped (stopped or starved)
        self._stopped_at = -1e9  # monotonic time it noticed that
        self._contact_lost_at = -1e9  # monotonic time of the last sign the router dropped it
        self.outage = outage
        self.outages = 0  # times this robot lost the whole team and got it back
        self._joined = asyncio.Event()  # a teammate's token (re)appeared
        self.duplicate_of: str | None = None  # an earlier agent's claim on this robot id
        self.robot = robot
        self.team = team
        self.bus = bus
        self.policy = policy
        self.where = where
        self.finished: dict[str, str] = {}  # robot -> "done" or "failed: why"
        self._lost: asyncio.Queue[str] = asyncio.Queue(maxsize=64)
        self.mine: dict[str, str] = {}  # instance -> what this robot committed
        self.theirs: dict[str, dict[str, str]] = {}  # instance -> robot -> what it committed
        self.splits: dict[str, dict[str, str]] = {}  # instance -> robot -> result, where they differ

    def link_lost(self) -> None:
        """Zenoh closed this robot's link to its router (a bus hook)."""
        self._contact_lost()

    def vanished(self, robot: str) -> None:
        """A teammate's token vanished, perhaps only for a moment (a bus hook). One that said it
        ended (its ``end`` mark comes before its token goes) left: no sign that this robot was
        dropped, even right after its own clock jumped (a loop that many agents share stalled)."""
        if robot in self.team and robot not in self.finished:
            self._contact_lost()

    def _contact_lost(self) -> None:
        """A sign that the router dropped this robot's session; together with a stop past the lease
        (in either order: ``clock`` looks back too), the team has dropped it: stop at once, before
        it acts on stale state (a grace would let it)."""
        self._contact_lost_at = time.monotonic()
        if self._was_stopped():
            with contextlib.suppress(asyncio.QueueFull):
                self._lost.put_nowait(_STOPPED)

    def cut(self, on: bool) -> None:
        """The bus lost its router (True) or has it back (False): a bus hook."""
        if on:
            with contextlib.suppress(asyncio.QueueFull):
                self._lost.put_nowait(_CUT)
        else:
            self._joined.set()

    def _cut_off(self) -> bool:
        """True when no teammate that has not finished is alive: this robot is the one cut off."""
        if self.bus.cut_off:
            return True
        waiting = [r for r in self.team if r != self.robot and r not in self.dropped and self.finished.get(r) != "done"]
        return len(waiting) > 1 and not (set(waiting) & self.bus.alive())

    def _was_stopped(self) -> bool:
        """True when this robot's clock jumped past the lease within the last few leases."""
        return self.stopped_s > self.lease and time.monotonic() - self._stopped_at < 3 * self.lease + 2 * TICK

    def _dropped_error(self) -> DroppedError:
        if self.dropped_by is not None:
            why = f"teammate {self.dropped_by!r} dropped it after it was out of reach for over the lease"
        else:
            why = (
                f"its process was stopped for at least {self.stopped_s:.1f} s, longer than the lease "
                f"({self.lease:g} s), so its session to the router was dropped, and its teammates went on "
                "without it"
            )
        return DroppedError(
            f"robot {self.robot!r} (this one) was dropped by its team: {why}; it stops rather than act on "
            f"what it knew before, while running {self.where()}"
        )

    async def clock(self) -> None:
        """Until cancelled: notice when this robot's own clock jumps by more than the lease."""
        last = time.monotonic()
        while True:
            await asyncio.sleep(TICK)
            now = time.monotonic()
            gap, last = now - last - TICK, now
            if gap > self.lease:
                self.stopped_s, self._stopped_at = gap, now
                _log.warning("this_robot_was_stopped", seconds=round(gap, 2), lease_s=self.lease)
                if self._contact_lost_at > now - gap - TICK:  # the sign came first, since it resumed
                    self._contact_lost()
            if self._held and self.stall > 0 and self.stalled is None:
                self._judge_stall(now)

    def _waited_on(self) -> dict[str, tuple[str, str]]:
        """Lost teammates that held a part of a team behavior this robot still runs: robot ->
        (that behavior, the part it ran). One whose behavior this robot has left is forgotten."""
        mine = tuple(self._stack())
        out = {}
        for robot, theirs in list(self._held.items()):
            n = 0
            while n < min(len(mine), len(theirs)) and mine[n] == theirs[n]:
                n += 1
            if n == 0 or n == len(theirs):
                del self._held[robot]  # no behavior in common any more, or it held nothing of its own
                continue
            out[robot] = (theirs[n - 1], theirs[n])
        return out

    def _judge_stall(self, now: float) -> None:
        """A team that waits on a robot that is gone says so: once no remaining member has moved
        (``MOVED_MM``) or changed behavior for ``stall`` s since the loss, the mission fails."""
        waited = self._waited_on()
        if not waited:
            return
        others = sorted(
            r for r in self.states if r not in self.dropped and r in self.bus.alive() and self.finished.get(r) is None
        )
        here: _Seen = (tuple(self._stack()), self._pose() if self._pose is not None else (0.0, 0.0))
        team = [here, *(self.states[r] for r in others)]
        if not self._mark or _moved(self._mark, team):
            self._mark, self._moved_at = tuple(team), max(self._moved_at, now)
            return
        if now - self._moved_at < self.stall:
            return
        robot, (parent, part) = next(iter(sorted(waited.items())))
        still = ", ".join([self.robot, *others])
        self.stalled = (
            f"the team cannot go on without robot {robot!r}: it was lost while it ran {part} under {parent}, "
            f"and no remaining member ({still}) has moved or changed behavior for {self.stall:g} s since "
            f"(on_member_lost: {self.policy}); while running {self.where()}"
        )
        _log.error("team_stalled", lost=robot, behavior=part, under=parent, seconds=self.stall)
        with contextlib.suppress(asyncio.QueueFull):
            self._lost.put_nowait(_STALLED)

    async def _ride_through(self) -> None:
        """Wait up to ``outage`` s for the team; PeerLostError naming this robot if it does not return."""
        _log.warning("team_unreachable", outage_s=self.outage, stack=self.where())
        try:
            async with asyncio.timeout(self.outage):
                while self._cut_off():
                    self._joined.clear()
                    await self._joined.wait()
        except TimeoutError:
            raise PeerLostError(
                f"robot {self.robot!r} (this one) lost contact with every teammate for over {self.outage:g} s: "
                f"the router or this robot's link is down, or it was paused; while running {self.where()}"
            ) from None
        self.outages += 1
        # the losses the outage caused are over; what it told about this robot is not: a teammate
        # that says it dropped this robot (its state often arrives before the ride-through ends),
        # a stop past the lease, a duplicate claim, each marked once, must survive the drain
        kept = [m for m in self._drain() if m in _MARKERS]
        self._adopting.clear()  # drained: the next state that lists them queues them again
        for m in dict.fromkeys(kept):
            self._lost.put_nowait(m)
        _log.warning("team_reachable_again", stack=self.where())

    def _drain(self) -> list[str]:
        out = []
        while not self._lost.empty():
            out.append(self._lost.get_nowait())
        return out

    def committed(self, instance: str, result: str) -> None:
        """This robot committed ``result`` for ``instance`` (a telemetry hook)."""
        self.mine[instance] = result
        self._bound(self.mine)
        self._compare(instance)

    def _compare(self, instance: str) -> None:
        mine = self.mine.get(instance)
        # a robot this one dropped decides without the team (and stops once it learns it): not a split
        others = {r: v for r, v in self.theirs.get(instance, {}).items() if r not in self.dropped}
        if mine is None or all(r == mine for r in others.values()) or instance in self.splits:
            return
        seen = {self.robot: mine, **others}
        self.splits[instance] = seen
        _log.error("split_detected", instance=instance, results=seen)

    @staticmethod
    def _bound(d: dict[str, Any]) -> None:
        while len(d) > MAX_KEPT:
            del d[next(iter(d))]

    def split_list(self) -> list[str]:
        """Each split as text: ``instance: a=x, b=y``."""
        return [describe_split(i, seen) for i, seen in self.splits.items()]

    def on_mark(self, robot: str, kind: str, value: str) -> None:
        """A teammate's mark (a bus hook): the spec it runs, or how it ended."""
        if robot == self.robot or robot not in self.team:
            return
        if kind == END and value in FINAL:
            self.finished.setdefault(robot, value)
        if kind != SPEC or robot in self.fingerprints:
            return
        spec = self.fingerprints[robot] = read_spec_mark(value)
        self.heard_spec.set()
        if self.fingerprint and spec != self.fingerprint and self.mismatch is None:
            self.mismatch = describe_mismatch(self.robot, self.fingerprint, robot, spec)
            _log.error("spec_mismatch", teammate=robot, error=self.mismatch)
            with contextlib.suppress(asyncio.QueueFull):
                self._lost.put_nowait(_MISMATCH)

    def on_state(self, state: RobotState) -> None:
        """Note a teammate's final state, and compare its commits with ours."""
        if state.sender == self.robot:
            return
        known = state.sender in self.team and state.sender not in self.dropped  # a robot dropped has no say
        if self.robot in state.dropped and known and self.dropped_by is None:
            self.dropped_by = state.sender
            with contextlib.suppress(asyncio.QueueFull):
                self._lost.put_nowait(_DROPPED)
        if known:
            for other in state.dropped:
                if (
                    other != self.robot
                    and other in self.team
                    and other not in self.dropped | self._adopting
                    and self.finished.get(other) != "done"
                ):
                    with contextlib.suppress(asyncio.QueueFull):
                        self._lost.put_nowait(f"{_ADOPT}{other}\0{state.sender}")
                        self._adopting.add(other)
        if known and len(state.pose) >= 2:
            self.states[state.sender] = (tuple(state.stack), (state.pose[0], state.pose[1]))
        if state.status in FINAL:
            self.finished[state.sender] = state.status if not state.error else f"{state.status}: {state.error}"
        commits = dict(state.recent)
        if state.stats is not None:
            commits.update(state.stats.commits)
        for instance, result in commits.items():
            self.theirs.setdefault(instance, {})[state.sender] = result
            self._compare(instance)
        self._bound(self.theirs)

    def on_commits(self, message: Commits) -> None:
        """What a teammate committed lately, meant for this robot (the one before it in those
        instances' rings, :func:`~bite.agent.telemetry.next_in_ring`): compare with ours."""
        if message.sender == self.robot or message.sender not in self.team:
            return
        for instance, result in message.commits.items():
            self.theirs.setdefault(instance, {})[message.sender] = result
            self._compare(instance)
        self._bound(self.theirs)

    def duplicate(self, earlier: str) -> None:
        """Another agent claimed this robot id earlier (a bus hook): this one must stop."""
        self.duplicate_of = earlier
        with contextlib.suppress(asyncio.QueueFull):
            self._lost.put_nowait(_DUPLICATE)

    def check_spec(self) -> None:
        """Raise :class:`SpecMismatchError` if a teammate runs another spec or configuration."""
        if self.mismatch is not None:
            raise SpecMismatchError(self.mismatch)

    def check_duplicate(self) -> None:
        """Raise :class:`DuplicateRobotError` if another agent holds this robot id."""
        if self.duplicate_of is not None:
            raise DuplicateRobotError(
                f"robot {self.robot!r} is already running (an agent that joined earlier claims it): "
                "this agent stops; give it another --robot"
            )

    def on_member(self, robot: str, joined: bool) -> None:
        """Liveliness changed (a bus membership listener)."""
        if joined:
            self._joined.set()
            if robot in self.dropped and self.on_rejoin is not None:
                self.on_rejoin(robot)
        elif robot in self.team and robot != self.robot:
            try:
                self._lost.put_nowait(robot)
            except asyncio.QueueFull:
                pass  # 64 losses pending: the mission is ending anyway

    async def run(self) -> None:
        """Until cancelled: raise :class:`PeerLostError` for a teammate lost before it was done."""
        while True:
            robot = await self._lost.get()
            self.check_duplicate()
            self.check_spec()
            if robot in (_DROPPED, _STOPPED):
                raise self._dropped_error()
            if robot == _STALLED:
                raise PeerLostError(self.stalled or "the team cannot go on")
            if robot.startswith(_ADOPT):  # a teammate dropped it: so does this robot (one view)
                robot, _, by = robot[len(_ADOPT) :].partition("\0")
                self._adopting.discard(robot)
                if robot not in self.dropped:
                    self._lose(robot, f"robot {robot!r} was dropped by teammate {by!r}")
                continue
            if robot == _CUT:
                await asyncio.sleep(LOSS_GRACE)
                if self._cut_off():
                    await self._ride_through()
                continue
            await asyncio.sleep(LOSS_GRACE)
            ended = self.finished.get(robot)
            if ended == "done" or robot in self.bus.alive() or robot in self.dropped:
                continue
            if self._cut_off():
                await self._ride_through()
                continue
            why = f"robot {robot!r} left ({ended})" if ended else f"robot {robot!r} was lost (liveliness)"
            self._lose(robot, why)

    def _lose(self, robot: str, why: str) -> None:
        """Drop ``robot`` for the rest of the mission as the policy says, or raise PeerLostError."""
        if self.policy == "reallocate" and self.on_lost is not None:
            _log.warning("member_lost_reallocating", lost=robot, stack=self.where())
            self._drop(robot)
            self.on_lost(robot)
        elif self.policy in ("continue", "reallocate"):
            _log.warning("member_lost", lost=robot, stack=self.where())
            self._drop(robot)
        else:
            raise PeerLostError(f"{why} while running {self.where()}")

    def _drop(self, robot: str) -> None:
        """``robot`` is out of this robot's view for the rest of the mission (its token may return)."""
        self.dropped.add(robot)
        self.bus.membership.exclude(robot)
        held = self.states.get(robot)
        if held is not None:
            self._held[robot] = held[0]
            self._mark, self._moved_at = (), time.monotonic()  # the wait is judged from the loss on
