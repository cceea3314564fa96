"""The Player driver against a real Player 3.1 server running Stage (skipped where none is installed)."""

from __future__ import annotations

import asyncio
import json
import math
import struct
import subprocess
import sys
from collections.abc import AsyncIterator
from pathlib import Path

import pytest

from bite.errors import RobotUnavailable
from bite.robots.player import PlayerClient, PlayerDriver, PlayerError, PlayerOptions, StageFleet, find_player, xdr
from bite.robots.player.client import NoAnswer
from bite.robots.player.fleet import free_ports, player_env, wait_for_server
from bite.robots.player.xdr import Header, Interf, Type

PLAYER = find_player()
needs_player = pytest.mark.skipif(
    PLAYER is None,
    reason="no Player server: install Player 3.x with Stage (CI runs the kit's install.sh), or set PLAYER_STAGE_PREFIX",
)
FIDUCIALS = {1: "a", 2: "b", 3: "c"}


async def _fleet(tmp_path: Path, poses: dict[str, tuple[float, float, float]], speed: float = 1.0) -> StageFleet:
    fleet = StageFleet(list(poses), poses, {}, workdir=tmp_path, speed=speed)
    await fleet.start()
    return fleet


@pytest.fixture
async def pair(tmp_path: Path) -> AsyncIterator[StageFleet]:
    """Three pioneers: a at the origin facing +x, b and c 2 m ahead of it, 0.5 m either side."""
    fleet = await _fleet(
        tmp_path, {"a": (0.0, 0.0, 0.0), "b": (2000.0, 500.0, math.pi), "c": (2000.0, -500.0, math.pi)}
    )
    try:
        yield fleet
    finally:
        await fleet.close()


async def _playerprint(port: int, count: int) -> list[tuple[float, float, float]]:
    """Poses printed by Player's own playerprint (a client nobody in this project wrote)."""
    assert PLAYER is not None
    binary = PLAYER.parent / "playerprint"
    env = {"LD_LIBRARY_PATH": str(PLAYER.parent.parent / "lib")}
    proc = await asyncio.create_subprocess_exec(
        str(binary), "-h", "127.0.0.1", "-p", str(port), "-c", str(count), "position2d",
        stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.STDOUT, env=env,
    )  # fmt: skip
    try:
        async with asyncio.timeout(20):
            out, _ = await proc.communicate()
    finally:
        if proc.returncode is None:
            proc.kill()
            await proc.wait()
    poses = []
    for line in out.decode(errors="replace").splitlines():
        parts = line.split()
        if len(parts) == 7 and not line.startswith("#"):
            poses.append((float(parts[0]), float(parts[1]), float(parts[2])))
    return poses


@needs_player
async def test_velocity_commanded_shows_in_odometry_and_playerprint(pair: StageFleet) -> None:
    """A walk command moves the Stage pioneer: our odometry and Player's playerprint both see it go."""
    opts = pair.options("a")
    async with PlayerDriver("a", opts, fiducials=FIDUCIALS) as d:
        start = d.latest
        assert (start.x, start.y) == pytest.approx((0.0, 0.0), abs=1.0)
        assert {"odometry", "laser", "fiducial"} <= d.capabilities and "head" not in d.capabilities
        assert d.geometry is not None and d.geometry.length == pytest.approx(0.44)
        d.walk(300.0, 0.0, 0.0)
        r = start
        for _ in range(100):
            r = await d.next_reading()
            if r.x > 150:
                break
        assert r.x > 150 and abs(r.y) < 20 and r.t > start.t
        printed = await _playerprint(opts.port, 6)
        assert len(printed) >= 3
        xs = [p[0] for p in printed]
        assert xs[-1] > xs[0] > 0.1  # metres, moving along +x while playerprint watched
        assert all(abs(p[1]) < 0.02 for p in printed)
        d.stop()
    assert d.stats.commands == 1 and d.stats.bad_frames == 0


@needs_player
async def test_teammates_are_seen_through_fiducials(pair: StageFleet) -> None:
    """Robot a sees b and c by their fiducial ids, at their true distance and bearing."""
    async with PlayerDriver("a", pair.options("a"), fiducials=FIDUCIALS) as d:
        r = d.latest
        for _ in range(20):
            if {s.robot for s in r.seen} == {"b", "c"}:
                break
            r = await d.next_reading()
        seen = {s.robot: s for s in r.seen}
        assert set(seen) == {"b", "c"}
        want = math.hypot(2000, 500)
        for who, side in (("b", 1), ("c", -1)):
            assert seen[who].distance == pytest.approx(want, abs=150)
            assert seen[who].bearing == pytest.approx(side * math.atan2(500, 2000), abs=0.05)
        assert 0 < r.sensors["obstacle_mm"] < 2100  # the laser's nearest return: a teammate ahead


@needs_player
async def test_unknown_devices_are_refused_by_name(pair: StageFleet) -> None:
    """A device the server lacks is named with host and port: from the device list at start, from
    the refused subscription, and from silence (Player never answers a request sent to a device it
    does not have)."""
    opts = pair.options("a")
    where = f"127.0.0.1:{opts.port}"
    with pytest.raises(PlayerError, match=rf"{where} has no position2d:3") as info:
        await PlayerDriver("a", PlayerOptions(host="127.0.0.1", port=opts.port, index=3)).start()
    assert "position2d:0" in str(info.value)  # what it does have
    with pytest.raises(PlayerError, match=rf"{where} has no blobfinder:4"):
        await PlayerDriver("a", PlayerOptions(port=opts.port, sensors=("fiducial", "blobfinder:4"))).start()
    async with PlayerClient("127.0.0.1", opts.port, timeout=0.3) as c:
        with pytest.raises(PlayerError, match=rf"{where} has no fiducial:9"):
            await c.subscribe(Interf.FIDUCIAL, 9)
        with pytest.raises(NoAnswer, match=rf"{where}: no answer from position2d:9"):
            await c.request(Interf.POSITION2D, 9, xdr.POSITION2D_REQ_GET_GEOM)
        assert (await c.subscribe(Interf.POSITION2D, 0)) == "stage"  # the link is still good


@needs_player
async def test_server_restart_mid_run_reconnects(pair: StageFleet) -> None:
    """Player restarted under a moving robot: the driver reconnects, resubscribes, resends its
    command, and its clock does not run back though the new server's starts at 0."""
    async with PlayerDriver("a", pair.options("a"), fiducials=FIDUCIALS) as d:
        d.walk(200.0, 0.0, 0.0)
        before = await d.next_reading()
        await pair.restart()
        r = await d.next_reading()
        for _ in range(50):
            if d.stats.reconnects and r.x > 20:
                break
            r = await d.next_reading()
        assert d.stats.reconnects == 1
        assert r.x > 20  # moving again from the restored start pose, on the command resent
        assert r.t >= before.t and d.clock.now() >= before.t


@needs_player
async def test_server_killed_makes_the_robot_unavailable(pair: StageFleet) -> None:
    """Player killed and not back within ``reconnect``: next_reading raises RobotUnavailable,
    naming the robot and the server."""
    opts = PlayerOptions(port=pair.options("a").port, reconnect=0.5)
    async with PlayerDriver("a", opts, fiducials=FIDUCIALS) as d:
        await d.next_reading()
        await pair.kill()

        async def read_until_lost() -> None:
            async with asyncio.timeout(10):
                while True:
                    await d.next_reading()

        with pytest.raises(RobotUnavailable, match=rf"Player robot a at 127.0.0.1:{opts.port}: connection lost"):
            await read_until_lost()


# -- a fast tier: a scripted server on loopback, for what a real one never sends -----------------


async def test_bad_frames_are_counted_and_dropped() -> None:
    """Frames that do not decode (a short odometry, an unknown type) are counted and dropped;
    the good frame after them still arrives, and the connection stays up."""
    got: list[Header] = []
    arrived = asyncio.Event()

    async def serve(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        writer.write(b"Player v.3.1.1-dev".ljust(32, b"\0"))
        good = struct.pack(">ddddddI", 1.0, 2.0, 0.5, 0, 0, 0, 0)
        for typ, payload in ((Type.DATA, good[:-1]), (9, b""), (Type.DATA, good)):
            writer.write(xdr.encode_header(Header(Interf.POSITION2D, 0, typ, 1, 3.0, len(payload))) + payload)
        await writer.drain()
        await reader.read()  # until the client leaves
        writer.close()

    def on_data(head: Header, body: bytes) -> None:
        xdr.decode_position2d(body)
        got.append(head)
        arrived.set()

    server = await asyncio.start_server(serve, "127.0.0.1", 0)
    port = server.sockets[0].getsockname()[1]
    async with server:
        async with PlayerClient("127.0.0.1", port, on_data=on_data) as c:
            async with asyncio.timeout(5):
                await arrived.wait()  # frames are handled in order: the bad ones came before
            assert len(got) == 1 and c.stats.bad == 2 and not c.closed.is_set()


async def test_unframeable_header_ends_the_link_not_the_program() -> None:
    """A header announcing an absurd size ends the connection (no next frame can be found);
    pending requests fail with ConnectionError instead of hanging."""

    async def serve(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        writer.write(b"Player v.3.1.1-dev".ljust(32, b"\0"))
        await reader.readexactly(xdr.HEADER_SIZE)  # the request
        writer.write(xdr.encode_header(Header(1, 0, Type.RESP_ACK, 1, 0.0, 0))[:36] + b"\xff\xff\xff\xff")
        await writer.drain()
        await reader.read()
        writer.close()

    server = await asyncio.start_server(serve, "127.0.0.1", 0)
    port = server.sockets[0].getsockname()[1]
    async with server, PlayerClient("127.0.0.1", port) as c:
        with pytest.raises(ConnectionError):
            await c.devices()
        assert c.closed.is_set()


@needs_player
async def test_stage_world_command_writes_a_world_player_serves(tmp_path: Path) -> None:
    """`bite stage-world SPEC -o DIR` writes a world and cfg that Player loads: every robot of the
    formation answers on its port, at its start pose from the spec (mm -> m, degrees -> rad)."""
    from typer.testing import CliRunner

    from cli.main import app

    base = free_ports(3)
    spec = str(Path(__file__).parent.parent / "examples" / "formation" / "formation.yaml")
    result = CliRunner().invoke(app, ["stage-world", spec, "-o", str(tmp_path), "--port", str(base)])
    assert result.exit_code == 0, result.output
    assert "b: fiducial 2" in result.output and f"--player 127.0.0.1:{base + 1}:0" in result.output
    assert PLAYER is not None
    proc = await asyncio.create_subprocess_exec(
        str(PLAYER), "robots.cfg", cwd=tmp_path, env=player_env(PLAYER),
        stdout=asyncio.subprocess.DEVNULL, stderr=asyncio.subprocess.DEVNULL,
    )  # fmt: skip
    try:
        for robot, port, y in (("a", base, 0.0), ("b", base + 1, 600.0), ("c", base + 2, -600.0)):
            async with asyncio.timeout(20):
                await wait_for_server(port, proc)
            async with PlayerDriver(robot, PlayerOptions(port=port)) as d:
                assert (d.latest.x, d.latest.y) == pytest.approx((0.0, y), abs=1.0)
    finally:
        proc.terminate()
        await proc.wait()


@needs_player
async def test_every_robot_on_one_port_by_device_index(tmp_path: Path) -> None:
    """With the `indices` layout all robots share one port; option `index` picks robot i's
    position2d:i, and its sensors default to index i too (robot b sees a and c by fiducial)."""
    from bite.robots.player import stage_robots, write_stage_world

    assert PLAYER is not None
    port = free_ports(1)
    poses = {"a": (0.0, 0.0, 0.0), "b": (2000.0, 0.0, math.pi), "c": (1000.0, 800.0, 0.0)}
    robots = stage_robots(list(poses), poses, {})
    write_stage_world(
        tmp_path, robots, port=port, layout="indices", includes=str(PLAYER.parent.parent / "share/stage/worlds")
    )
    proc = await asyncio.create_subprocess_exec(
        str(PLAYER), "robots.cfg", cwd=tmp_path, env=player_env(PLAYER),
        stdout=asyncio.subprocess.DEVNULL, stderr=asyncio.subprocess.DEVNULL,
    )  # fmt: skip
    try:
        async with asyncio.timeout(20):
            await wait_for_server(port, proc)
        async with PlayerDriver("b", PlayerOptions(port=port, index=1), fiducials=FIDUCIALS) as d:
            assert (d.latest.x, d.latest.y) == pytest.approx((2000.0, 0.0), abs=1.0)
            r = d.latest
            for _ in range(20):
                if {s.robot for s in r.seen} == {"a", "c"}:
                    break
                r = await d.next_reading()
            assert {s.robot for s in r.seen} == {"a", "c"}
    finally:
        proc.terminate()
        await proc.wait()


def test_stage_world_refuses_a_bad_spec_and_layout(tmp_path: Path) -> None:
    """A missing spec file or an unknown --layout exits 2 with the reason, writing nothing."""
    from typer.testing import CliRunner

    from cli.main import app

    result = CliRunner().invoke(app, ["stage-world", str(tmp_path / "none.yaml"), "-o", str(tmp_path / "w")])
    assert result.exit_code == 2 and "cannot read the file" in result.output
    spec = str(Path(__file__).parent.parent / "examples" / "formation" / "formation.yaml")
    result = CliRunner().invoke(app, ["stage-world", spec, "-o", str(tmp_path / "w"), "--layout", "grid"])
    assert result.exit_code == 2 and "--layout grid" in result.output
    assert not (tmp_path / "w").exists()


# -- whole teams on Stage: one bite-agent process per robot, through a `bite router` process ------

FORMATION = Path(__file__).parent.parent / "examples" / "formation" / "formation.yaml"
SPEED = "4"  # Stage's simulated time at four times the wall clock (the cfg's speedup): the run takes ~15 s


@pytest.fixture
async def stage_team(tmp_path: Path) -> AsyncIterator[StageFleet]:
    """The formation's three robots as Stage pioneers at their spec start poses, at SPEED."""
    from bite.agent.assembly import start_pose
    from bite.spec import load_team

    team = load_team(FORMATION)
    poses = {r: start_pose(team, r) for r in team.robots}
    fleet = StageFleet(team.robots, poses, team.attributes(), workdir=tmp_path / "stage", speed=float(SPEED))
    (tmp_path / "stage").mkdir()
    await fleet.start()
    try:
        yield fleet
    finally:
        await fleet.close()


async def _player_agent(fleet: StageFleet, robot: str, endpoint: str, report: Path, *extra: str) -> object:
    from test_team import start

    port = fleet.options(robot).port
    return await start(
        sys.executable, "-m", "bite_cli.agent", "--spec", str(FORMATION), "--robot", robot, "--connect", endpoint,
        "--driver", "player", "--player", f"127.0.0.1:{port}:0", "--speed", SPEED, "--report", str(report),
        "--log-level", "warning", *extra,
    )  # fmt: skip


@needs_player
@pytest.mark.slow
async def test_formation_on_stage_one_process_per_robot_through_a_router(
    stage_team: StageFleet, tmp_path: Path
) -> None:
    """The formation completes on three Stage pioneers, each driven by its own bite-agent process
    through a `bite router` process, teammates seen by fiducial; Stage's ground truth shows the
    team walked the 6 m course."""
    from test_team import start_router, stop

    router, endpoint = await start_router()
    try:
        agents = {r: await _player_agent(stage_team, r, endpoint, tmp_path / f"{r}.json") for r in "abc"}
        async with asyncio.TaskGroup() as tg:
            truth = tg.create_task(stage_team.watch())
            try:
                async with asyncio.timeout(100):
                    codes = {r: await p.wait() for r, p in agents.items()}  # type: ignore[attr-defined]
            finally:
                truth.cancel()
    finally:
        for p in agents.values():
            await stop(p)  # type: ignore[arg-type]
        await stop(router)
    assert codes == {"a": 0, "b": 0, "c": 0}
    reports = {r: json.loads((tmp_path / f"{r}.json").read_text()) for r in "abc"}
    assert all(rep["status"] == "done" and rep["stats"]["decisions"] == 7 for rep in reports.values())
    assert "formation_error.mean" in reports["b"]["stats"]["extras"]  # followers measured their slots by fiducial
    assert stage_team.world is not None
    lead = max(stage_team.world.bodies.values(), key=lambda b: b.x)
    assert lead.x > 5900  # Stage's own pose of the leader: past the course's 6 m mark


@needs_player
@pytest.mark.slow
async def test_player_killed_mid_mission_the_team_learns_the_robots_are_lost(
    stage_team: StageFleet, tmp_path: Path
) -> None:
    """Player killed while the team walks: each agent's driver gives up after its reconnect window,
    and the agents end failed, naming the robot and the server that went away."""
    from test_team import start_router, stop

    from bite.bus import Bus, BusConfig, BusEvents

    router, endpoint = await start_router()
    walking = asyncio.Event()
    events = BusEvents(state=lambda s: walking.set() if "walk_t" in s.stack else None)
    monitor = Bus("formation", "monitor", BusConfig(connect=(endpoint,)), events=events)
    await monitor.start(monitor_states=True, token=False)
    agents = {}
    try:
        for r in "abc":
            report = tmp_path / f"{r}.json"
            agents[r] = await _player_agent(stage_team, r, endpoint, report, "--driver-option", "reconnect=1")
        async with asyncio.timeout(60):
            await walking.wait()
            await stage_team.kill()
            codes = {r: await p.wait() for r, p in agents.items()}  # type: ignore[attr-defined]
    finally:
        await monitor.close()
        for p in agents.values():
            await stop(p)  # type: ignore[arg-type]
        await stop(router)
    assert set(codes.values()) == {1}
    for r in "abc":
        rep = json.loads((tmp_path / f"{r}.json").read_text())
        port = stage_team.options(r).port
        assert rep["status"] == "failed"
        assert f"Player robot {r} at 127.0.0.1:{port}: connection lost" in rep["error"]


# -- without a server ------------------------------------------------------------------------------


def test_bite_run_without_player_says_what_to_install(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    """`bite run --driver player` where no player binary is found exits 2 with one line saying
    what to install, before anything starts; a --player-prefix without bin/player is named."""
    from typer.testing import CliRunner

    import bite.robots.player.fleet as fleet_module
    from cli.main import app

    monkeypatch.setenv("PATH", str(tmp_path))
    monkeypatch.delenv("PLAYER_STAGE_PREFIX", raising=False)
    monkeypatch.setattr(fleet_module, "DEFAULT_PREFIX", tmp_path / "none")
    result = CliRunner().invoke(app, ["run", str(FORMATION), "--driver", "player"])
    assert result.exit_code == 2
    assert "error: driver player: no Player server found: install Player 3.x with the Stage plugin" in result.output
    result = CliRunner().invoke(app, ["run", str(FORMATION), "--driver", "player", "--player-prefix", str(tmp_path)])
    assert result.exit_code == 2 and f"--player-prefix {tmp_path}: no executable" in result.output


def test_stage_world_places_robots_from_the_spec_in_metres_and_degrees() -> None:
    """The generated world has one pioneer per robot at its start pose (mm -> m, rad -> degrees),
    fiducial ids by team order unless an attribute sets one, and a cfg per layout."""
    from bite.robots.player import stage_robots, stage_world

    robots = stage_robots(
        ["a", "b"],
        {"a": (1000.0, -500.0, math.pi / 2), "b": (0.0, 0.0, 0.0)},
        {"a": {"color": "pink"}, "b": {"fiducial": 7}},
    )
    world, cfg = stage_world(robots, port=7000, speedup=2)
    assert 'bot( name "a" color "pink" fiducial_return 1 pose [ 1.000 -0.500 0 90.00 ] )' in world
    assert 'bot( name "b" color "green" fiducial_return 7 pose [ 0.000 0.000 0 0.00 ] )' in world
    assert 'provides [ "7000:simulation:0" ]' in cfg and "speedup 2 )" in cfg
    assert '"7001:position2d:0"' in cfg and '"7001:laser:0"' in cfg
    _, shared = stage_world(robots, port=7000, layout="indices")
    assert '"7000:position2d:1" "7000:ranger:2" "7000:ranger:3" "7000:fiducial:1"' in shared


@needs_player
@pytest.mark.slow
def test_mixed_team_of_aibos_and_stage_pioneers_completes(tmp_path: Path) -> None:
    """`bite run` of the survey example: two simulated AIBOs (the run's default driver) and two
    Stage pioneers (the spec's `driver: player`) finish one mission in step; each walked its
    2 m out and back in its own simulator's ground truth."""
    spec = Path(__file__).parent.parent / "examples" / "survey" / "survey.yaml"
    out = tmp_path / "run.json"
    cmd = [sys.executable, "-m", "bite_cli.main", "run", str(spec), "--speed", "2", "--json", str(out)]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=100)
    assert done.returncode == 0, done.stderr[-2000:]
    summary = json.loads(out.read_text())
    robots = {r["robot"]: r for r in summary["robots"]}
    assert set(robots) == {"aibo1", "aibo2", "pioneer1", "pioneer2"}
    for r in robots.values():
        assert r["status"] == "done" and r["distance_mm"] == pytest.approx(2000, abs=150)
    assert "adapter.worldstate_per_s" in robots["aibo1"]["stats"]["extras"]  # driven through the Tekkotsu adapter
    assert "player_readings_per_s" in robots["pioneer1"]["stats"]["extras"]  # driven through Player


@needs_player
async def test_push_mode_and_the_blobfinder(pair: StageFleet) -> None:
    """In PUSH mode readings still follow Stage's steps (sim time advancing); with the blobfinder
    subscribed the robot also reports the colour blobs in view and declares a camera."""
    port = pair.options("a").port
    opts = PlayerOptions(port=port, mode="push", sensors=("fiducial", "laser", "blobfinder"))
    async with PlayerDriver("a", opts, fiducials=FIDUCIALS) as d:
        assert {"camera", "fiducial", "laser"} <= d.capabilities
        times = [(await d.next_reading()).t for _ in range(5)]
        assert times == sorted(times) and times[-1] > times[0]
        assert d.latest.sensors["blobs"] >= 1  # b and c ahead, in their colours
        assert d.client is not None and d.client.stats.synchs == 0  # no PULL rounds
