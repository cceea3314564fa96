"""The driver seam: drivers found by name, options validated once, per-robot drivers, ready drivers."""

from __future__ import annotations

import asyncio
import textwrap
from pathlib import Path

import msgspec
import pytest

from bite.agent.assembly import driver_choice, open_agent
from bite.agent.config import AgentConfig, agent_config
from bite.bus import Router
from bite.errors import ConfigError, SpecError
from bite.robots import (
    Built,
    DriverBase,
    DriverChoice,
    DriverContext,
    DriverPlugin,
    KinematicWorld,
    Reading,
    WallClock,
    driver_names,
    plugin,
    register,
)
from bite.spec import load_team
from bite.team.runner import run_team, team_config

from conftest import FORMATION
from test_errors_cli import bite

GUARD = 60.0  # hang guard for whole runs, not a performance bound


class ToyOptions(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """The toy's options."""

    wheel_mm: float = 50.0


class ToyDriver(DriverBase):
    """A robot that is wherever it was told to be: it integrates nothing and reads its pose back."""

    capabilities = frozenset({"odometry"})

    def __init__(self, robot: str, pose: tuple[float, float, float], wheel_mm: float) -> None:
        self.robot = robot
        self.wheel_mm = wheel_mm
        self.clock = WallClock()
        self.latest = Reading(self.clock.now(), *pose)
        self.started = self.closed = False
        self.commands: list[tuple[float, float, float]] = []

    async def start(self) -> None:
        self.started = True

    async def close(self) -> None:
        self.closed = True

    def walk(self, forward: float, strafe: float, turn: float) -> None:
        self.commands.append((forward, strafe, turn))

    def head(self, pan: float, tilt: float = 0.0) -> None:
        pass

    async def next_reading(self) -> Reading:
        await asyncio.sleep(0.05)
        self.latest = Reading(self.clock.now(), self.latest.x, self.latest.y, self.latest.heading)
        return self.latest

    def figures(self, wall_s: float) -> dict[str, float]:
        return {"toy.commands": float(len(self.commands))}


BUILT: list[ToyDriver] = []


def build_toy(options: ToyOptions, ctx: DriverContext) -> Built:
    driver = ToyDriver(ctx.robot, ctx.pose, options.wheel_mm)
    BUILT.append(driver)
    return Built(driver)


TOY = DriverPlugin(name="toy", options=ToyOptions, build=build_toy, summary="a toy robot for the seam's tests")


def _spec(tmp_path: Path, *others: str) -> str:
    """A two-robot team whose robot b names its own driver; each robot waits a moment and is done."""
    (tmp_path / "seam_tasks.py").write_text(
        textwrap.dedent(
            """
            from bite import Taskwork

            class Nudge(Taskwork):
                async def run(self) -> None:
                    self.ctx.robot.walk(100.0, 0.0, 0.0)
                    await self.ctx.clock.sleep(0.5)
            """
        )
    )
    robots = ["{id: a}", *(others or ["{id: b, driver: {kind: toy, wheel_mm: 80}}"])]
    spec = tmp_path / "team.yaml"
    lines = ["mission: seam", "robots:", *(f"  - {r}" for r in robots), "start: nudge", "behaviors:"]
    spec.write_text("\n".join([*lines, '  nudge: {taskwork: "seam_tasks:Nudge"}', ""]))
    return str(spec)


def test_bites_own_drivers_are_found_by_name_through_the_entry_points() -> None:
    """kinematic and aibo are registered as bite.drivers entry points and load as plugins."""
    assert {"aibo", "kinematic"} <= set(driver_names())
    assert plugin("kinematic").name == "kinematic" and plugin("aibo").fleet is not None


def test_an_unknown_driver_is_named_with_the_known_ones_and_a_guess() -> None:
    """A misspelt driver is refused at the config's path, suggesting the closest name."""
    with pytest.raises(ConfigError, match=r"unknown driver 'aibp' \(did you mean aibo\?\).* - at `\$\.driver\.kind`"):
        agent_config(spec="s.yaml", robot="a", driver="aibp")


def test_driver_options_are_validated_once_by_the_drivers_own_struct() -> None:
    """A wrong option is refused naming $.driver.<field>, from flat or nested mappings alike;
    the JSON an agent process gets decodes to the same validated options."""
    register(TOY)
    with pytest.raises(ConfigError, match=r"\$\.driver\.wheel_mm"):
        agent_config(spec="s.yaml", robot="a", driver={"kind": "toy", "wheel_mm": "big"})
    with pytest.raises(ConfigError, match=r"Object contains unknown field `wheels` - at `\$\.driver`"):
        agent_config(spec="s.yaml", robot="a", driver={"kind": "toy", "options": {"wheels": 3}})
    cfg = agent_config(spec="s.yaml", robot="a", driver={"kind": "toy", "wheel_mm": 70})
    assert cfg.driver == DriverChoice("toy", {"wheel_mm": 70})
    again = AgentConfig.from_json(cfg.to_json())
    assert again.driver_options() == ToyOptions(wheel_mm=70)
    with pytest.raises(ConfigError, match=r"\$\.driver\.wheel_mm"):
        AgentConfig.from_json(cfg.to_json().replace(b"70", b'"x"'))


def test_a_robot_names_its_driver_in_the_spec_and_the_config_gives_the_rest(tmp_path: Path) -> None:
    """The spec's per-robot driver wins over the run's default (bite run --driver); the config's
    options of the same driver go on top."""
    register(TOY)
    team = load_team(_spec(tmp_path))
    default = agent_config(spec=team.file, robot="b", driver="aibo")
    assert driver_choice(default, team, default=True) == DriverChoice("toy", {"wheel_mm": 80})  # the spec's
    untold = agent_config(spec=team.file, robot="b")
    assert driver_choice(untold, team) == DriverChoice("toy", {"wheel_mm": 80})
    over = agent_config(spec=team.file, robot="b", driver={"kind": "toy", "wheel_mm": 90})
    assert driver_choice(over, team) == DriverChoice("toy", {"wheel_mm": 90})
    assert driver_choice(agent_config(spec=team.file, robot="a"), team) == DriverChoice("kinematic")


async def test_a_config_naming_another_driver_than_the_spec_is_refused_before_anything_starts(
    tmp_path: Path,
) -> None:
    """bite-agent --driver aibo for a robot the spec makes a toy is a ConfigError naming both."""
    register(TOY)
    team = load_team(_spec(tmp_path))
    cfg = agent_config(spec=team.file, robot="b", driver={"kind": "aibo"})
    with pytest.raises(ConfigError, match=r"robot b is a toy robot in .*team\.yaml, not aibo"):
        async with open_agent(cfg, team):
            pass


def test_a_spec_naming_an_unknown_driver_or_a_bad_option_is_refused_with_its_path(tmp_path: Path) -> None:
    """`robots[1].driver` must name a registered driver whose options accept what is given:
    every problem reported at once, with its path (an enum's values, an unknown option's guess)."""
    spec = _spec(tmp_path, "{id: b, driver: {kind: aibo, model: ERS-9, prt_offset: 3}}", "{id: c, driver: plaier}")
    with pytest.raises(SpecError) as err:
        load_team(spec)
    text = str(err.value)
    assert "robots[1].driver.model" in text and "ERS-9' (one of: ERS-210, ERS-220, ERS-7)" in text, text
    assert "robots[1].driver.prt_offset" in text and "(did you mean port_offset?)" in text, text
    assert "robots[2].driver" in text and "unknown driver 'plaier'" in text, text


async def test_a_team_mixes_drivers_each_robot_built_by_its_own(tmp_path: Path) -> None:
    """In one in-process team robot a is kinematic (the run's default) and robot b the toy the
    spec names, with the spec's option: both finish, and only b's commands reach the toy."""
    register(TOY)
    BUILT.clear()
    team = load_team(_spec(tmp_path))
    async with asyncio.timeout(GUARD):
        report = await run_team(team, team_config(team, driver="kinematic", speed=5.0))
    assert report.ok, [r.error for r in report.reports]
    assert [(d.robot, d.wheel_mm) for d in BUILT] == [("b", 80.0)]
    toy = BUILT[0]
    assert toy.started and toy.closed and toy.commands == [(100.0, 0.0, 0.0)]
    stats = {r.robot: r.stats.extras for r in report.reports}
    assert stats["b"].get("toy.commands") == 1.0 and "toy.commands" not in stats["a"]
    assert report.distance("a") > 0 and report.distance("b") == 0.0  # a walked in the shared world


async def test_open_agent_takes_a_ready_driver_with_no_registry(tmp_path: Path) -> None:
    """open_agent(cfg, driver=...) runs the agent on the driver handed in (as httpx's transport=):
    no plugin is looked up, and the driver is started and closed by the agent's run."""
    spec = _spec(tmp_path, "{id: b}")
    team = load_team(spec)
    world = KinematicWorld(speed=5.0)
    ready = ToyDriver("a", (0.0, 0.0, 0.0), 1.0)
    other = world.add("b", 0.0, 600.0, 0.0)
    async with asyncio.timeout(GUARD), Router(()) as router:
        bus = {"connect": list(router.endpoints)}
        cfg_a = agent_config(spec=spec, robot="a", bus=bus, speed=5.0)
        cfg_b = agent_config(spec=spec, robot="b", bus=bus, speed=5.0)
        async with open_agent(cfg_a, team, driver=ready) as a, open_agent(cfg_b, team, driver=other) as b:
            async with asyncio.TaskGroup() as tg:
                ticker = tg.create_task(world.run())
                try:
                    reports = await asyncio.gather(a.run(), b.run())
                finally:
                    ticker.cancel()
    assert [r.status for r in reports] == ["done", "done"], [r.error for r in reports]
    assert ready.started and ready.closed and ready.commands == [(100.0, 0.0, 0.0)]


def test_bite_agent_refuses_a_drivers_flag_under_another_driver() -> None:
    """--player under --driver aibo, or --ros-namespace with the spec's kinematic robot: exit 2,
    naming the flag and the driver it belongs to."""
    result = bite("--spec", str(FORMATION), "--robot", "a", "--driver", "aibo", "--player", "h:6665", cli="agent")
    assert result.returncode == 2 and "--player applies only with --driver player (the driver is aibo)" in (
        result.stderr
    ), result.stderr
    result = bite("--spec", str(FORMATION), "--robot", "a", "--ros-namespace", "/a", cli="agent")
    assert result.returncode == 2 and "--ros-namespace applies only with --driver ros2 (the driver is kinematic)" in (
        result.stderr
    ), result.stderr
    result = bite("--spec", str(FORMATION), "--robot", "a", "--driver", "aibo", "--driver-option", "nope", cli="agent")
    assert result.returncode == 2 and "--driver-option wants KEY=VALUE" in result.stderr, result.stderr


def test_bite_drivers_lists_the_installed_drivers() -> None:
    """`bite drivers` names each registered driver with what it drives."""
    result = bite("drivers")
    assert result.returncode == 0, result.stderr
    assert "kinematic" in result.stdout and "Tekkotsu" in result.stdout
