"""Idle means idle: the simulated world and the state publisher wake only when something changes."""

from __future__ import annotations

import asyncio
from typing import Any

from bite.agent.telemetry import Telemetry
from bite.bus import RobotState
from bite.robots import KinematicWorld

from aibo_helpers import until


async def test_an_idle_world_sleeps_until_a_command_wakes_it_and_its_clock_still_runs() -> None:
    """No steps while nothing moves (a long heartbeat), steps again on a command, time never stalls."""
    world = KinematicWorld(heartbeat=30.0)
    driver = world.add("a", 0.0, 0.0, 0.0)
    ticker = asyncio.create_task(world.run())
    try:
        await until(lambda: world.steps >= 1)  # the first step happens at once
        t0 = world.now()
        await until(lambda: world.now() > t0)  # the clock reads elapsed time while the world sleeps
        assert world.steps == 1
        driver.walk(100.0, 0.0, 0.0)
        reading = await asyncio.wait_for(driver.next_reading(), 5)  # the command woke the world
        await until(lambda: driver.latest.x > 0)
        assert reading.t >= t0 and world.steps > 1
        driver.stop()
        await until(lambda: not world._active())
        x = driver.latest.x
        await until(lambda: world.now() > world.t)
        assert driver.latest.x == x  # stopped: nothing moves
    finally:
        ticker.cancel()


class _Bus:
    """Captures the states a telemetry publishes."""

    def __init__(self) -> None:
        self.states: list[tuple[RobotState, bool]] = []
        self.where: list[str | None] = []  # the subteam each state was published for
        self.published = asyncio.Event()

    def publish_commits(self, to: str, commits: dict[str, str]) -> None:
        pass  # what the ring's next member compares: not what these tests look at

    def publish_state(
        self, state: RobotState, *, subteam: str | None = "", final: bool = False, wide: bool = False
    ) -> None:
        self.states.append((state, final))
        self.where.append(subteam)
        self.published.set()

    def scope(self, subteams: Any) -> None:
        pass  # which subteams it subscribes to: nothing to capture here


class _Run:
    depth = 0


def _frame(name: str, subteam: str, members: str, *, team: bool = True) -> Any:
    """A stack frame as the telemetry reads it: a behavior (team or not) run by ``members``."""
    behavior = type("B", (), {"team": team})()
    return type("F", (), {"name": name, "subteam": subteam, "members": frozenset(members), "behavior": behavior})()


async def test_stack_changes_are_coalesced_into_the_newest_state_and_a_final_state_goes_at_once() -> None:
    """Ten stack changes in a row make one state, with the last stack; a final state is not held back."""
    world = KinematicWorld()
    bus = _Bus()
    t = Telemetry("a", bus, world.add("a", 0.0, 0.0, 0.0))  # type: ignore[arg-type]
    t.running = True
    t.publish("running")  # a state just went: the next change waits for the interval
    bus.published.clear()
    frames: Any = ()
    for i in range(10):
        frames = tuple(_frame(f"b{j}", "team", "ab") for j in range(i + 1))
        t.stack(_Run(), frames)  # type: ignore[arg-type]
    await asyncio.wait_for(bus.published.wait(), 5)
    assert len(bus.states) == 2 and bus.states[1][0].stack == [f"b{j}" for j in range(10)]
    t.stack(_Run(), frames[:1])  # type: ignore[arg-type]
    t.publish("done")  # final: at once, and the pending change is folded into it
    assert bus.states[-1][1] and bus.states[-1][0].status == "done" and len(bus.states) == 3
    assert t._flush is None  # nothing else is pending


async def test_a_state_goes_to_the_subteam_last_entered_and_stays_there_while_the_robot_works_alone() -> None:
    """Before the mission: monitors only (None); in a squad: the squad; back out, and lingering
    alone afterwards (an individual behavior), still the squad; entering a team behavior of the
    whole team again: the team."""
    world = KinematicWorld()
    bus = _Bus()
    t = Telemetry("a", bus, world.add("a", 0.0, 0.0, 0.0))  # type: ignore[arg-type]
    t.publish("joining")
    root, squad = _frame("squads", "team", "abcd"), _frame("squad_0", "a+b", "ab")
    t.running = True
    for frames in ((root,), (root, squad), (root, squad, _frame("vote", "a+b", "ab")), (root, squad), (root,), ()):
        t.stack(_Run(), frames)  # type: ignore[arg-type]
        t.publish("running")
    t.stack(_Run(), (_frame("linger", "team", "abcd", team=False),))  # type: ignore[arg-type]
    t.publish("running")
    t.stack(_Run(), (_frame("regroup", "team", "abcd"),))  # type: ignore[arg-type]
    t.publish("done")
    assert bus.where == [None, "team", "a+b", "a+b", "a+b", "a+b", "a+b", "a+b", "team"]


async def test_a_heartbeat_goes_to_monitors_only_unless_the_robot_dropped_a_teammate() -> None:
    """A heartbeat repeats what teammates have: monitors only (None); one that lists a dropped
    teammate goes to the robot's subteam, which takes the drop up."""
    world = KinematicWorld()
    bus = _Bus()
    gone: list[str] = []
    t = Telemetry("a", bus, world.add("a", 0.0, 0.0, 0.0), dropped=lambda: gone)  # type: ignore[arg-type]
    t.running = True
    t.stack(_Run(), (_frame("squad_0", "a+b", "ab"),))  # type: ignore[arg-type]
    t.publish("running", beat=True)
    gone.append("b")
    t.publish("running", beat=True)
    t.publish("running")
    assert bus.where == [None, "a+b", "a+b"]
