"""The simulated AIBO against Tekkotsu's own client logic, and the adapter against real Tekkotsu names (real TCP)."""

from __future__ import annotations

import asyncio
import itertools
import math
import struct

import pytest

from bite.robots.aibo import MODELS, PORTS, SPEEDS, decode_worldstate
from bite.robots.aibo.controller import ControllerClient
from bite.robots.aibo.protocol import load_names

from aibo_helpers import (
    GuiListener,
    connect,
    connect_retry,
    driving,
    read_until,
    rec,
    sim_world,
    until,
    world_time_passes,
)


async def gui(host: str) -> tuple[GuiListener, asyncio.StreamWriter]:
    """Connect as ControllerGUI does: !hello, !dump_stack, !refresh, and read the answers."""
    r, w = await connect(host, PORTS.controller)
    w.write(b"!hello\n!dump_stack\n!refresh\n")
    g = GuiListener(r)
    await g.until("refresh")
    return g, w


# -- the Controller (10020) as ControllerGUI sees it --------------------------------------------------


async def test_refresh_blocks_parse_as_controllergui_parses_them() -> None:
    """Connect, enter TekkotsuMon, start and stop the walk, go back: every message parses as the Java client's."""
    async with sim_world("a") as (_, sims):
        g, w = await gui(sims["a"].host)
        assert g.hello == 1 and g.titles == ["Root Control"]
        root = g.menus[-1]
        assert [t for _, _, t, _ in root][3] == "TekkotsuMon" and root[3][0]  # a submenu
        assert root[0][1] and not any(sel for _, sel, _, _ in root[1:])  # the first item hilighted
        w.write(b"!hilight 3\n!select\n")  # what a double-click sends
        await g.until("refresh", lambda: g.titles[-1] == "TekkotsuMon")
        assert len(g.menus) == 2
        assert g.items() == [
            "#EStopController",
            "HeadController",
            "RawCam",  # the camera's servers, in 5.x's sorted order
            "SegCam",
            "WalkController",
            "World State Serializer",
        ]
        assert g.menus[-1][4][3] == f"Listens to walk commands coming in from port {PORTS.walk}"
        w.write(b"!hilight 4\n!select\n")
        await g.until("refresh", lambda: "#WalkController" in g.items())
        assert g.loaded["WalkGUI"] == ("org.tekkotsu.mon.WalkGUI", PORTS.walk) and len(g.menus) == 2
        desc = g.menus[-1][4][3]
        assert desc.startswith("Class WalkController: ")
        w.write(b"!select\n")  # the hilight stayed on the item: select it again to stop it
        await g.until("refresh", lambda: "WalkController" in g.items())
        assert g.closed == ["WalkGUI"]
        w.write(b"!cancel\n!dump_stack\n")
        await g.until("stack_dump")
        assert g.titles == ["Root Control"] and len(g.menus) == 1


async def test_hello_count_grows_across_connections() -> None:
    """!hello counts for the whole boot, so a reconnecting GUI does not take it for a fresh robot."""
    async with sim_world("a") as (_, sims):
        host = sims["a"].host
        g, w = await gui(host)
        w.close()
        await w.wait_closed()
        r2, w2 = await connect_retry(host, PORTS.controller)
        w2.write(b"!hello\n")
        g2 = GuiListener(r2)
        await g2.until("hello")
        assert (g.hello, g2.hello) == (1, 2)


@pytest.mark.parametrize(("flavor", "item"), [("5.x", "WalkController"), ("4.x", "Walk Remote Control")])
async def test_root_toggles_a_server_as_the_gui_buttons_do(flavor: str, item: str) -> None:
    """!root "TekkotsuMon" "<walk item>" (the GUI's Walk button, 4.x scripts) starts the walk, then stops it."""
    async with sim_world("a", flavor=flavor) as (_, sims):
        sim = sims["a"]
        g, w = await gui(sim.host)
        w.write(f'!root "TekkotsuMon" "{item}"\n'.encode())
        await g.until("stack_dump")
        assert g.loaded["WalkGUI"][1] == PORTS.walk and sim.running("walk")
        _, ww = await connect(sim.host, PORTS.walk)  # it listens
        ww.close()
        w.write(f'!root "TekkotsuMon" "{item}"\n'.encode())  # matched by name, whatever its '#'
        await g.until("stack_dump")
        assert g.closed == ["WalkGUI"] and not sim.running("walk")


async def test_worldstate_announces_the_record_gui_and_serves_pids() -> None:
    """The WorldState item loads org.tekkotsu.mon.WorldStateRecordGUI on 10031 and starts the PID stream on 10032."""
    async with sim_world("a") as (_, sims):
        sim = sims["a"]
        g, w = await gui(sim.host)
        w.write(b'!select "World State Serializer"\n')
        await g.until("load")
        name = "org.tekkotsu.mon.WorldStateRecordGUI"
        assert g.loaded == {name: (name, PORTS.worldstate)}
        r, _ = await connect_retry(sim.host, PORTS.pids)
        n = MODELS["ERS-7"].pid_joints
        data = await asyncio.wait_for(r.readexactly(8 + 12 * n), 5)
        _ts, joints = struct.unpack_from("<II", data)
        assert joints == n == 18 and len(data) == 224


@pytest.mark.parametrize(("flavor", "running", "stopped"), [
    ("5.x", "#EStopController", "EStopController"),
    ("4.x", "#EStopControllerBehavior", "-EStopControllerBehavior"),
])  # fmt: skip
async def test_estop_item_stops_the_estop_server(flavor: str, running: str, stopped: str) -> None:
    """Selecting the running e-stop item stops its server (10053 refuses); selecting it again restarts it."""
    async with sim_world("a", flavor=flavor) as (_, sims):
        sim = sims["a"]
        g, w = await gui(sim.host)
        w.write(b'!select "TekkotsuMon"\n')
        await g.until("refresh", lambda: g.titles[-1] == "TekkotsuMon")
        assert running in g.items()
        w.write(f'!select "{running}"\n'.encode())
        await g.until("refresh", lambda: stopped in g.items())
        with pytest.raises(ConnectionRefusedError):
            await connect(sim.host, PORTS.estop)
        w.write(f'!select "{stopped}"\n'.encode())
        await g.until("refresh", lambda: running in g.items())
        _, ew = await connect(sim.host, PORTS.estop)
        ew.close()


async def test_vision_slot_takes_a_server_with_callables() -> None:
    """A server attached to the vision slot appears under its flavor's name and is started and stopped by the menu."""
    async with sim_world("a") as (_, sims):
        sim = sims["a"]
        calls: list[str] = []

        async def start() -> None:
            calls.append("start")

        async def stop() -> None:
            calls.append("stop")

        sim.attach_server("rawcam", start, stop, port=10011, gui=("org.tekkotsu.mon.VisionGUI", "RawVisionGUI"))
        g, w = await gui(sim.host)
        w.write(b'!select "TekkotsuMon"\n')
        await g.until("refresh", lambda: g.titles[-1] == "TekkotsuMon")
        assert g.items()[2] == "RawCam"
        w.write(b'!select "RawCam"\n!select "#RawCam"\n')
        await g.until("close")
        assert calls == ["start", "stop"] and g.closed == ["RawVisionGUI"]


async def test_console_takes_controller_commands_and_prints_menus() -> None:
    """On 10001, with no GUI connected, commands work and menus print as Tekkotsu's console shows them."""
    async with sim_world("a") as (_, sims):
        sim = sims["a"]
        r, w = await connect(sim.host, PORTS.console)
        w.write(b"!refresh\n")
        text = (await read_until(r, b"Vision Pipeline\n")).decode()
        assert text.startswith("Root Control:\n**0. User Behaviors\n  1. Framework Demos\n")  # empty here: '.'
        assert "  3> TekkotsuMon\n" in text  # a submenu: '>'
        w.write(b'!select "TekkotsuMon"\n')
        text = (await read_until(r, b"World State Serializer\n")).decode()
        assert "TekkotsuMon:\n**0. #EStopController\n  1. HeadController\n" in text
        w.write(b'!select "WalkController"\n')
        await until(lambda: sim.running("walk"))


# -- the simulated robot's body --------------------------------------------------------------------


async def test_estop_freezes_every_joint() -> None:
    """Under e-stop neither the body nor any head joint (tilt, pan, nod) moves; released, they all do."""
    async with sim_world("a", speed=4.0) as (world, sims):
        sim = sims["a"]
        g, w = await gui(sim.host)
        w.write(b'!select "HeadController"\n!select "WalkController"\n')
        await g.until("load", lambda: len(g.loaded) == 2)
        _, hw = await connect(sim.host, PORTS.head)
        _, ww = await connect(sim.host, PORTS.walk)
        assert sim.estopped
        hw.write(rec(b"t", -1.0) + rec(b"p", 1.0) + rec(b"r", 1.0))
        ww.write(rec(b"f", 1.0))
        await world_time_passes(world, 1.0)
        assert sim.joints == [0.0, 0.0, 0.0] and world.pose("a") == (0.0, 0.0, 0.0)
        sim.press_back_twice()  # released
        await world_time_passes(world, 1.0)
        m = MODELS["ERS-7"]
        assert sim.joints == pytest.approx([m.tilt[0], m.pan[1], m.roll[1]])
        assert world.pose("a")[0] > 100


async def test_head_joints_slew_at_tekkotsus_speeds() -> None:
    """Pan and nod move at 5.78 rad/s and tilt at 3.185 rad/s, as WorldState packets show."""
    async with sim_world("a", speed=1.0) as (_, sims):
        sim = sims["a"]
        g, w = await gui(sim.host)
        w.write(b'!select "HeadController"\n!select "World State Serializer"\n')
        await g.until("load", lambda: len(g.loaded) == 2)
        _, hw = await connect(sim.host, PORTS.head)
        r, _ = await connect_retry(sim.host, PORTS.worldstate)
        m = MODELS["ERS-7"]
        sim.press_back_twice()
        hw.write(rec(b"t", -1.0) + rec(b"p", 1.0) + rec(b"r", 1.0))
        samples = []
        for _ in range(30):  # about 1 s of packets
            ws, _ = decode_worldstate(await asyncio.wait_for(r.readexactly(m.packet_bytes), 5), "ERS-7")
            samples.append((ws.timestamp / 1000.0, ws.head(m)))
        for joint, target, speed in (
            (0, m.tilt[0], SPEEDS.tilt),
            (1, m.pan[1], SPEEDS.pan),
            (2, m.roll[1], SPEEDS.roll),
        ):
            mid = [(t, abs(h[joint])) for t, h in samples if 0.15 * abs(target) < abs(h[joint]) < 0.85 * abs(target)]
            assert len(mid) >= 2, (joint, mid)  # each packet shows the joints at its own timestamp
            assert slope(mid) == pytest.approx(speed, rel=0.05)


def slope(points: list[tuple[float, float]]) -> float:
    """Least-squares slope of (x, y) points."""
    n = len(points)
    mx = sum(x for x, _ in points) / n
    my = sum(y for _, y in points) / n
    return sum((x - mx) * (y - my) for x, y in points) / sum((x - mx) ** 2 for x, _ in points)


@pytest.mark.parametrize(("command", "axis", "expected"), [
    (rec(b"f", 1.0), 0, SPEEDS.forward),
    (rec(b"f", -1.0), 0, -SPEEDS.reverse),
    (rec(b"s", 1.0), 1, SPEEDS.strafe),
    (rec(b"r", 1.0), 2, SPEEDS.turn),
])  # fmt: skip
async def test_walk_speeds_are_those_of_the_default_walk_file(command: bytes, axis: int, expected: float) -> None:
    """Full forward, reverse, strafe and turn move at 160, 156, 103 mm/s and 2.03 rad/s (reverse has its own limit)."""
    async with sim_world("a", speed=4.0) as (world, sims):
        sim = sims["a"]
        g, w = await gui(sim.host)
        w.write(b'!select "WalkController"\n')
        await g.until("load")
        _, ww = await connect(sim.host, PORTS.walk)
        sim.press_back_twice()
        ww.write(command)
        await world_time_passes(world, 0.3)
        t0, p0 = world.t, world.pose("a")
        await world_time_passes(world, 0.5)
        t1, p1 = world.t, world.pose("a")
        assert (p1[axis] - p0[axis]) / (t1 - t0) == pytest.approx(expected, rel=0.02)


async def test_worldstate_one_packet_per_sensor_frame() -> None:
    """Timestamps rise by exactly 32 ms, frame numbers by 4, never repeated; a 100 ms interval gives 128 ms."""
    async with sim_world("a", speed=2.0) as (world, sims):
        sim = sims["a"]
        g, w = await gui(sim.host)
        w.write(b'!select "World State Serializer"\n')
        await g.until("load")
        r, _ = await connect_retry(sim.host, PORTS.worldstate)
        size = MODELS["ERS-7"].packet_bytes

        async def packets(n: int) -> list[tuple[int, int]]:
            out = []
            for _ in range(n):
                ws, _ = decode_worldstate(await asyncio.wait_for(r.readexactly(size), 5), "ERS-7")
                out.append((ws.timestamp, ws.frame))
            return out

        got = await packets(60)
        deltas = [b[0] - a[0] for a, b in itertools.pairwise(got)]
        assert all(d > 0 and d % 32 == 0 for d in deltas), deltas
        assert deltas.count(32) >= 0.9 * len(deltas)
        assert all(b[1] - a[1] == (b[0] - a[0]) // 8 for a, b in itertools.pairwise(got))
        w.write(b"!set main.worldState_interval=100\n")
        await world_time_passes(world, 0.3)
        got = await packets(15)
        assert {b[0] - a[0] for a, b in itertools.pairwise(got[5:])} == {128}


async def test_5x_walk_stops_on_its_500ms_check() -> None:
    """A 5.x walk server whose client left stops at its next 500 ms check, not at once, and closes WalkGUI."""
    async with sim_world("a", speed=2.0) as (world, sims):
        sim = sims["a"]
        g, w = await gui(sim.host)
        w.write(b'!select "WalkController"\n')
        await g.until("load")
        _, ww = await connect(sim.host, PORTS.walk)
        ww.write(rec(b"f", 0.5))
        await until(lambda: sim.counters.records == 1)
        ww.close()
        await ww.wait_closed()
        await g.until("close")
        stopped_after = world.t - sim.last_command_at
        assert 0.5 <= stopped_after <= 0.5 + 0.1  # the check's period, plus at most a few world steps
        assert sim.counters.comm_checks == 1 and g.closed == ["WalkGUI"]


# -- the adapter against real Tekkotsu names --------------------------------------------------------


@pytest.mark.parametrize("flavor", ["5.x", "4.x", "2.4"])
async def test_adapter_detects_the_flavor_without_waiting(flavor: str) -> None:
    """The adapter learns the flavor from the menu (2.4 from its WorldState) and starts well inside its timeout."""
    async with sim_world("a", flavor=flavor) as (world, sims):
        sim = sims["a"]
        async with driving(world, sim) as d:
            assert d.flavor == flavor
            assert all(sim.running(s) for s in ("walk", "head", "worldstate"))
            assert d.stats.selects == 3  # one per server, under the flavor's own names
            assert d.stats.started_in / d.connect_timeout < 0.3


async def test_adapter_told_the_wrong_flavor_follows_the_menu() -> None:
    """Configured for 5.x but meeting a 4.x robot, the adapter selects the 4.x names its menu shows."""
    async with sim_world("a", flavor="4.x") as (world, sims):
        async with driving(world, sims["a"], flavor="5.x") as d:
            assert d.flavor == "4.x" and d.stats.selects == 3
            assert d.stats.started_in / d.connect_timeout < 0.3


async def test_adapter_leaves_running_servers_running() -> None:
    """Servers already on (shown with '#') are connected to, not toggled off by a !select."""
    async with sim_world("a") as (world, sims):
        sim = sims["a"]
        sim.autostart = True
        await sim.servers["walk"].turn_on()
        await sim.servers["head"].turn_on()
        await sim.servers["worldstate"].turn_on()
        async with driving(world, sim) as d:
            assert d.stats.selects == 0 and d.flavor == "5.x"
            assert all(sim.running(s) for s in ("walk", "head", "worldstate"))
            await d.next_reading()


def test_old_announcement_names_are_still_recognised() -> None:
    """A load carrying the menu item's name (as simulators before this one sent) counts like the window's name."""
    assert {"WalkGUI", "WalkController", "Walk Remote Control"} <= load_names("walk")
    assert {"org.tekkotsu.mon.WorldStateRecordGUI", "World State Serializer"} <= load_names("worldstate")
    ctl = ControllerClient("a", None, ("walk", "head", "worldstate"))
    ctl.on_load("WalkController", 10150)
    ctl.on_load("Head Remote Control", 10152)
    assert ctl.running == {"walk": True, "head": True, "worldstate": False}
    assert ctl.ports == {"walk": 10150, "head": 10152}


async def test_adapter_5x_walk_reconnect_does_not_wait_out_a_timeout() -> None:
    """After a drop, and after the walk server was stopped, the walk is back in a small fraction of the timeout."""
    async with sim_world("a") as (world, sims):
        sim = sims["a"]
        async with driving(world, sim) as d:
            d.walk(150.0, 0.0, 0.0)
            await world_time_passes(world, 0.5)
            sim.drop_connections()  # the server still runs when the adapter is back: no select needed
            await until(lambda: d.stats.reconnects == 1)
            assert d.stats.last_reconnect / d.connect_timeout < 0.2 and d.stats.selects == 3
            await sim.servers["walk"].turn_off()  # stopped (a GUI, or the 5.x check): close WalkGUI
            await until(lambda: d.stats.reconnects == 2)
            assert d.stats.last_reconnect / d.connect_timeout < 0.2 and d.stats.selects == 4
            x0 = world.pose("a")[0]
            await world_time_passes(world, 1.0)
            assert world.pose("a")[0] > x0 + 50 and sim.running("walk")


@pytest.mark.parametrize("forward", [120.0, -120.0])
async def test_adapter_dead_reckons_with_the_same_speed_table(forward: float) -> None:
    """Asked for ±120 mm/s, the adapter sends 120/160 forward or 120/156 reverse and its pose follows the robot."""
    async with sim_world("a", speed=4.0) as (world, sims):
        sim = sims["a"]
        async with driving(world, sim) as d:
            d.walk(forward, 0.0, 0.3)
            await until(lambda: sim.body.cmd != (0.0, 0.0, 0.0))  # from here the robot walks as asked
            r0, p0 = d.latest, world.pose("a")
            limit = SPEEDS.forward if forward > 0 else SPEEDS.reverse
            assert sim.components == pytest.approx([forward / limit, 0.0, 0.3 / SPEEDS.turn])
            await world_time_passes(world, 3.0)
            d.stop()  # sent at once; compared at rest, so no reading lags the robot
            await until(lambda: sim.body.cmd == (0.0, 0.0, 0.0))
            await world_time_passes(world, 0.3)
            r1, p1 = d.latest, world.pose("a")
            moved = math.dist(p0[:2], p1[:2])
            assert math.dist((r1.x - r0.x, r1.y - r0.y), (p1[0] - p0[0], p1[1] - p0[1])) < 0.05 * moved
            assert r1.heading - r0.heading == pytest.approx(p1[2] - p0[2], rel=0.05)
