"""The logging setup: what a hot path asks before it builds an event below the level."""

from __future__ import annotations

import asyncio

from structlog.testing import capture_logs

from bite.agent.telemetry import Telemetry
from bite.bus import DecisionRecord, RobotState
from bite.kernel import BehaviorGraph
from bite.logs import LEVELS, configure_logging, reset_logging
from bite.robots import KinematicWorld

from kernel_helpers import B, Recorder, controls


class _Bus:
    """Takes what a telemetry publishes."""

    def __init__(self) -> None:
        self.records: list[DecisionRecord] = []

    def publish_decision(self, record: DecisionRecord) -> None:
        self.records.append(record)

    def publish_commits(self, to: str, commits: dict[str, str]) -> None:
        pass  # what the ring's next member compares: not what these tests look at

    def publish_state(
        self, state: RobotState, *, subteam: str | None = "", final: bool = False, wide: bool = False
    ) -> None:
        pass

    def scope(self, subteams: object) -> None:
        pass  # which subteams it subscribes to: not what these tests look at


async def _decide_once() -> tuple[list[str], int]:
    """One SF1 decision observed by a telemetry: the events logged, the records published."""
    g = BehaviorGraph([B("s", team=True, next=["x", "y"], points={"decide": "SF1"}), B("x"), B("y")], "s")
    bus = _Bus()
    telemetry = Telemetry("a", bus, KinematicWorld().add("a", 0.0, 0.0, 0.0))  # type: ignore[arg-type]
    (c,) = controls(g, ["a"], Recorder(), observer=telemetry)
    with capture_logs() as logs:
        await asyncio.wait_for(c.run(), 5)
    return [e["event"] for e in logs], len(bus.records)


def test_the_levels_follow_the_configuration() -> None:
    """Unconfigured, everything is kept; a warning level drops info; reset keeps everything again."""
    assert LEVELS.info
    configure_logging("warning", json=True)
    assert not LEVELS.info
    configure_logging("info", json=True)
    assert LEVELS.info
    configure_logging("error", json=True)
    reset_logging()
    assert LEVELS.info


async def test_a_decision_is_logged_at_info_and_skipped_below_it_but_always_recorded() -> None:
    """The telemetry's per-decision event is built only when the level keeps it; its record goes either way."""
    configure_logging("info", json=True)
    assert await _decide_once() == (["decision"], 1)
    configure_logging("warning", json=True)
    assert await _decide_once() == ([], 1)
