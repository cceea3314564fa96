"""docs/drivers.md's toy driver, taken out of the page and run: the guide's code works as written."""

from __future__ import annotations

import asyncio
import importlib.util
import re
import sys
import textwrap
from pathlib import Path
from types import ModuleType

import pytest

from bite.errors import ConfigError, RobotUnavailable
from bite.robots import DriverContext, DriverPlugin, driver_options, register
from bite.spec import load_team
from bite.team.runner import run_team, team_config

DOC = Path(__file__).parent.parent / "docs" / "drivers.md"
MARK = "<!-- toy driver: tests/test_drivers_doc.py runs the next python block -->"


@pytest.fixture(scope="module")
def dot(tmp_path_factory: pytest.TempPathFactory) -> ModuleType:
    """The page's toy driver as a module of its own (written out as a package would ship it)."""
    text = DOC.read_text()
    assert MARK in text, "docs/drivers.md lost its toy driver"
    block = re.search(r"```python\n(.*?)```", text[text.index(MARK) :], re.S)
    assert block is not None
    path = tmp_path_factory.mktemp("dot") / "dot_driver.py"
    path.write_text(block.group(1))
    spec = importlib.util.spec_from_file_location("dot_driver", path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules["dot_driver"] = module
    spec.loader.exec_module(module)
    return module


async def test_the_toy_driver_moves_as_commanded_and_is_refused_when_off(dot: ModuleType) -> None:
    """Built by its plugin, the dot integrates its commands into odometry; closed, it says so."""
    plugin: DriverPlugin = dot.DRIVER
    ctx = DriverContext(robot="d", robots=("d",), pose=(0.0, 0.0, 0.0), speed=1.0)
    built = plugin.build(plugin.validate({"rate": 50}), ctx)
    driver = built.driver
    assert driver.capabilities == frozenset({"odometry"})
    async with driver:
        driver.walk(1000.0, 0.0, 0.0)  # clamped to max_speed
        first = await driver.next_reading()
        r = first
        for _ in range(10):
            r = await driver.next_reading()
        assert r.x > first.x and r.x - first.x <= 300.0 * (r.t - first.t) + 1e-6
    with pytest.raises(RobotUnavailable, match="dot d is switched off"):
        await driver.next_reading()


def test_the_toy_drivers_options_are_checked_by_its_struct(dot: ModuleType) -> None:
    """Registered, the dot's options are validated by the one function; a bad one names its path."""
    register(dot.DRIVER)
    assert driver_options("dot", {"rate": 5}).rate == 5  # type: ignore[attr-defined]
    with pytest.raises(ConfigError, match=r"\$\.driver\.rate"):
        driver_options("dot", {"rate": "fast"})
    with pytest.raises(ConfigError):
        driver_options("dot", {"wheels": 3})


async def test_a_mission_runs_on_the_toy_driver_named_in_the_spec(dot: ModuleType, tmp_path: Path) -> None:
    """A one-robot spec naming `driver: {kind: dot, rate: 50}` runs to done: the robot walked."""
    register(dot.DRIVER)
    (tmp_path / "dot_tasks.py").write_text(
        textwrap.dedent(
            """
            from bite import Reading, Taskwork

            class Forward(Taskwork):
                def step(self, r: Reading) -> bool:
                    self.ctx.robot.walk(200.0, 0.0, 0.0)
                    return r.x >= 100.0
            """
        )
    )
    spec = tmp_path / "dot.yaml"
    spec.write_text(
        "mission: dot\nrobots:\n  - {id: d, driver: {kind: dot, rate: 50}}\nstart: forward\n"
        'behaviors:\n  forward: {taskwork: "dot_tasks:Forward"}\n'
    )
    team = load_team(spec)
    async with asyncio.timeout(60):
        report = await run_team(team, team_config(team, driver="kinematic"))
    assert report.ok, [r.error for r in report.reports]
