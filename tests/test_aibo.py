"""The simulated AIBO's Tekkotsu quirks, and the adapter against it, over real TCP on loopback."""

from __future__ import annotations

import asyncio
import math
import socket
import struct
import sys

import pytest

from bite.errors import RobotUnavailable
from bite.robots.aibo import MODELS, PORTS, SPEEDS, AiboDriver, WorldState, decode_worldstate, encode_worldstate

from aibo_helpers import connect, connect_retry, driving, read_until, rec, select, sim_world, until, world_time_passes

# -- the simulator, spoken to byte by byte ----------------------------------------------------------


async def test_servers_are_off_until_selected_and_toggle() -> None:
    """Walk does not listen at boot; !select starts it (announced by load), #name stops it."""
    async with sim_world("a") as (_, sims):
        host = sims["a"].host
        with pytest.raises(ConnectionRefusedError):
            await connect(host, PORTS.walk)
        r, w = await select(host, "NoSuchServer")  # unknown names are ignored
        w.write(b'!select "WalkController"\n')
        load = b"load\norg.tekkotsu.mon.WalkGUI\nWalkGUI\n10050\n\n"  # the window's name, not the item's
        assert load in await read_until(r, load)
        assert not sims["a"].counters.refused
        _, ww = await connect(host, PORTS.walk)
        ww.close()
        w.write(b'!select "#WalkController"\n')
        assert b"close\nWalkGUI\n" in await read_until(r, b"close\nWalkGUI\n")
        with pytest.raises(ConnectionRefusedError):
            await connect(host, PORTS.walk)


async def test_one_client_per_port() -> None:
    """While a client holds the e-stop port a second connect is refused; it listens again after."""
    async with sim_world("a") as (_, sims):
        host = sims["a"].host
        _, w1 = await connect(host, PORTS.estop)
        with pytest.raises(ConnectionRefusedError):
            await connect(host, PORTS.estop)
        w1.close()
        await w1.wait_closed()
        _, w2 = await connect_retry(host, PORTS.estop)  # the daemon listens again once the first is gone
        w2.close()


async def test_boots_in_estop_and_splits_lines_on_newline_only() -> None:
    """The robot starts stopped; 'stop\\r\\n' is refused (\\r kept); start/stop push off/on."""
    async with sim_world("a") as (_, sims):
        sim = sims["a"]
        r, w = await connect(sim.host, PORTS.estop)
        w.write(b"refresh\n")
        assert await read_until(r, b"\n") == b"on\n"
        w.write(b"start\n")
        assert await read_until(r, b"\n") == b"off\n"
        w.write(b"stop\r\n")
        w.write(b"refresh\n")
        assert await read_until(r, b"\n") == b"off\n"  # still running: 'stop\r' was refused
        assert sim.counters.estop_bad == ["stop\r"]
        w.write(b"st")
        w.close()
        r2, w2 = await connect_retry(sim.host, PORTS.estop)
        w2.write(b"op\n")  # the line buffer persists across connections: "st" + "op"
        assert await read_until(r2, b"\n") == b"on\n"
        assert sim.estopped


async def test_walk_deadman_zeroes_velocity_but_keeps_components() -> None:
    """3 s without a record stops the robot; the stored f stays, so an r alone resumes forward."""
    async with sim_world("a", flavor="4.x") as (world, sims):
        sim = sims["a"]
        cr, _ = await select(sim.host, "Walk Remote Control")
        await read_until(cr, b"WalkGUI\n10050\n")
        _, w = await connect(sim.host, PORTS.walk)
        sim.estopped = False
        w.write(rec(b"f", 1.0))
        await world_time_passes(world, 0.5)
        assert sim.velocity[0] == pytest.approx(SPEEDS.forward)
        await world_time_passes(world, 3.2)
        assert sim.velocity == (0.0, 0.0, 0.0) and sim.counters.deadman_fired == 1
        assert sim.components[0] == 1.0
        w.write(rec(b"r", 0.2))
        await world_time_passes(world, 0.2)
        assert sim.velocity == pytest.approx((SPEEDS.forward, 0.0, 0.2 * SPEEDS.turn))


async def test_reassembly_buffer_is_shared_and_never_resyncs() -> None:
    """A partial record left by a dropped client shifts every record of the next one."""
    async with sim_world("a", flavor="4.x") as (world, sims):
        sim = sims["a"]
        cr, _ = await select(sim.host, "Walk Remote Control")
        await read_until(cr, b"WalkGUI\n10050\n")
        _, w = await connect(sim.host, PORTS.walk)
        w.write(rec(b"f", 0.5)[:2])  # two stray bytes, then the link drops
        await w.drain()
        w.close()
        _, w2 = await connect_retry(sim.host, PORTS.walk)
        w2.write(rec(b"s", 0.25) + rec(b"r", 0.25))
        await world_time_passes(world, 0.3)
        assert sim.counters.records == 2  # 2 + 10 bytes: two records, misaligned
        assert sim.components[1:] == [0.0, 0.0]  # neither s nor r landed as sent


async def test_no_reply_on_walk_and_head_and_garbage_is_survived() -> None:
    """Walk and head never answer; NaN and garbage are counted, never fatal."""
    async with sim_world("a") as (world, sims):
        sim = sims["a"]
        cr, cw = await select(sim.host, "WalkController")
        cw.write(b'!select "HeadController"\n')
        await read_until(cr, b"10052\n")
        wr, ww = await connect(sim.host, PORTS.walk)
        hr, hw = await connect(sim.host, PORTS.head)
        ww.write(rec(b"f", math.nan) + rec(b"x", 1.0) + b"\xff" * 13)
        hw.write(rec(b"p", math.inf) + rec(b"q", 0.1))
        cw.write(b'!select "unbalanced\n')  # does not parse: logged, no reply
        await world_time_passes(world, 0.3)
        with pytest.raises(TimeoutError):
            await asyncio.wait_for(wr.read(1), 0.2)
        with pytest.raises(TimeoutError):
            await asyncio.wait_for(hr.read(1), 0.2)
        assert sim.counters.nan >= 2 and sim.counters.unknown >= 2 and sim.counters.controller_malformed == 1
        assert all(math.isfinite(v) for v in world.pose("a"))
        cw.write(b"!hello\n")
        assert b"hello\n" in await read_until(cr, b"hello\n")


@pytest.mark.parametrize("model", sorted(MODELS))
async def test_worldstate_packets_match_each_model(model: str) -> None:
    """WorldState (format A) carries the model name and its counts; the head follows commands."""
    async with sim_world("a", model=model) as (world, sims):
        sim = sims["a"]
        cr, cw = await select(sim.host, "World State Serializer")
        cw.write(b'!select "HeadController"\n')
        await read_until(cr, b"10052\n")
        _, hw = await connect(sim.host, PORTS.head)
        sim.estopped = False
        hw.write(rec(b"p", 1.0))
        await world_time_passes(world, 1.0)
        r, _ = await connect_retry(sim.host, PORTS.worldstate)
        data = await r.readexactly(MODELS[model].packet_bytes)
        ws, used = decode_worldstate(data, model)
        m = MODELS[model]
        assert used == m.packet_bytes == {"ERS-7": 374, "ERS-210": 292, "ERS-220": 316}[model]
        assert (len(ws.outputs), len(ws.sensors), len(ws.buttons), len(ws.duties)) == (
            m.outputs,
            m.sensors,
            m.buttons,
            m.pid_joints,
        )
        assert ws.head(m)[1] == pytest.approx(m.pan[1], abs=1e-4)


async def test_worldstate_rate_and_drops_when_the_client_is_slow() -> None:
    """About 31 packets per second of world time; a client that does not read loses packets, not the link."""
    async with sim_world("a", speed=5.0) as (world, sims):
        sim = sims["a"]
        cr, _ = await select(sim.host, "World State Serializer")
        await read_until(cr, b"10031\n")
        # a client that really does not read (asyncio streams would read eagerly behind our back)
        sock = await asyncio.to_thread(slow_client, sim.host, PORTS.worldstate)
        t0, n0 = world.t, sim.counters.pushed + sim.counters.dropped
        await world_time_passes(world, 4.0)
        per_s = (sim.counters.pushed + sim.counters.dropped - n0) / (world.t - t0)
        assert 27 <= per_s <= 33
        assert sim.counters.dropped > 0  # we never read: the socket filled and packets were dropped
        sock.settimeout(5)
        data = await asyncio.to_thread(sock.recv, 4096)
        sock.close()
        assert data.startswith(b"ERS-7\0")


def slow_client(host: str, port: int) -> socket.socket:
    """A blocking socket with a small receive window, connected (it reads only when told)."""
    s = socket.socket()
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 2048)
    s.settimeout(5)
    s.connect((host, port))
    return s


def test_format_b_has_no_name_and_no_frame() -> None:
    """Tekkotsu 2.4's layout round-trips: timestamp, counted positions/sensors/buttons, uncounted duties."""
    ws = WorldState("", 1234, 0, [0.1] * 18, [2.0] * 11, [0.0] * 10, [0.5] * 18)
    data = encode_worldstate(ws, "2.4")
    assert len(data) == 4 + 4 + 72 + 4 + 44 + 4 + 40 + 72
    back, used = decode_worldstate(data)
    assert used == len(data) and back.timestamp == 1234 and back.duties == pytest.approx([0.5] * 18)
    assert struct.unpack_from("<i", data)[0] == 1234


# -- the adapter against the simulator -----------------------------------------------------------------


async def test_adapter_drives_the_robot_and_reads_it() -> None:
    """start() selects, connects, releases the e-stop; walk and head move the simulated robot."""
    async with sim_world("a", "b") as (world, sims):
        sim = sims["a"]
        async with driving(world, sim, pose=(0.0, 0.0, 0.0)) as d:
            assert not sim.estopped and d.flavor == "5.x"
            d.walk(150.0, 0.0, 0.0)
            d.head(1.4)  # look left, where b stands
            saw_b = False
            for i in range(40):
                r = await d.next_reading()
                saw_b = saw_b or any(s.robot == "b" for s in r.seen)
                if i == 10:  # the walk command has reached the robot by now
                    r0, x0 = r, world.pose("a")[0]
            x, _, _ = world.pose("a")
            assert x > 100 and r.x - r0.x == pytest.approx(x - x0, rel=0.1)  # dead reckoning follows the robot
            assert r.head_pan == pytest.approx(1.4, abs=0.05)
            assert saw_b  # b stands to the left, where the head looks
            assert "sensor_NearIRDist" in r.sensors
        assert sim.estopped  # shut down: e-stop engaged
        assert all(n % 5 == 0 for n in sim.counters.walk_bytes)  # whole records only


async def test_a_cancelled_close_is_not_swallowed_and_still_closes_the_links() -> None:
    """Cancelling the task that tears the adapter down, while it waits for the adapter's own
    tasks, ends that task cancelled (the cancellation reaches its caller) with every link closed."""
    async with sim_world("a") as (world, sims), driving(world, sims["a"]) as d:
        teardown = asyncio.create_task(d._teardown())
        for _ in range(100):  # the teardown takes the group on its first step
            if d._tg is None:
                break
            await asyncio.sleep(0)
        assert d._tg is None
        teardown.cancel()
        with pytest.raises(asyncio.CancelledError):
            await teardown
        assert teardown.cancelled()
        assert not any(link.up for link in d._links.values())


async def test_a_kinematic_robot_walks_at_an_ers7s_limits_as_the_simulated_aibo_does() -> None:
    """The kinematic world's limits are Tekkotsu's ERS-7 walk (160 forward, 156 backward, 103
    sideways, 2.03 rad/s), the simulated AIBO's own, not the walk engine's 180/140/1.8 fallback."""
    from bite.robots import KinematicWorld, Limits

    lim = Limits()
    assert (lim.forward, lim.reverse, lim.strafe, lim.turn) == (
        SPEEDS.forward,
        SPEEDS.reverse,
        SPEEDS.strafe,
        SPEEDS.turn,
    )
    world = KinematicWorld()
    d = world.add("a", 0.0, 0.0, 0.0)
    d.walk(1000.0, 0.0, 0.0)
    world.step(1.0)
    assert world.pose("a")[0] == pytest.approx(160.0)
    d.walk(-1000.0, -1000.0, 0.0)
    world.step(1.0)
    x, y, _ = world.pose("a")
    assert x == pytest.approx(160.0 - 156.0) and y == pytest.approx(-103.0)
    d.walk(0.0, 0.0, -50.0)
    world.step(0.5)
    assert world.pose("a")[2] == pytest.approx(-2.03 * 0.5)


async def test_adapter_clamps() -> None:
    """Values beyond the robot's range are clamped to -1..1 (ERS-7 tilt to -1..0)."""
    async with sim_world("a") as (world, sims):
        sim = sims["a"]
        async with driving(world, sim) as d:
            d.walk(10_000.0, -10_000.0, math.nan)
            d.head(5.0, tilt=1.0)
            await world_time_passes(world, 0.5)
            assert sim.components == [1.0, -1.0, 0.0]
            assert sim.head_target[0] == 0.0 and sim.head_target[1] == pytest.approx(MODELS["ERS-7"].pan[1])


async def test_adapter_reconnects_and_reselects_after_a_drop() -> None:
    """When the link drops mid-walk, the adapter reconnects, re-selects walk (5.x stopped it) and resumes."""
    async with sim_world("a") as (world, sims):
        sim = sims["a"]
        async with driving(world, sim, perception="truth") as d:
            d.walk(150.0, 0.0, 0.0)
            await world_time_passes(world, 1.0)
            sim.drop_connections()
            await world_time_passes(world, 0.2)
            await until(lambda: d.stats.reconnects > 0)
            x0 = world.pose("a")[0]
            await world_time_passes(world, 1.0)
            assert world.pose("a")[0] > x0 + 50  # walking again
            assert sim.running("walk") and not sim.estopped
            assert all(n % 5 == 0 for n in sim.counters.walk_bytes)  # no partial record, ever
            lines = d.stats.perception_lines
            await until(lambda: d.stats.perception_lines > lines + 5)  # the perception feed is back too


async def test_garbled_worldstate_is_logged_and_resynchronised() -> None:
    """A garbled packet is counted and skipped; readings go on from the next packet."""
    async with sim_world("a") as (world, sims):
        sim = sims["a"]
        async with driving(world, sim) as d:
            await d.next_reading()
            sim.garble_next_worldstate(2)
            for _ in range(20):
                await d.next_reading()
            assert d.stats.garbled >= 1


async def test_wrong_model_is_refused() -> None:
    """An adapter told ERS-7 that meets an ERS-210 fails start() at once, naming both, and never reconnects."""
    async with sim_world("a", model="ERS-210") as (world, sims):
        sim = sims["a"]
        d = AiboDriver("a", sim.host, speed=world.speed, model="ERS-7")
        with pytest.raises(RobotUnavailable, match=r"ERS-210.*expected 'ERS-7'"):
            await d.start()
        await world_time_passes(world, 2.0)  # nothing keeps knocking on the robot's ports
        assert d.stats.reconnects == 0
        assert sim.connections("worldstate") == 1 and sim.connections("controller") == 1


@pytest.mark.parametrize(("flavor", "stops_at_once"), [("5.x", True), ("4.x", False)])
async def test_killed_client_stops_the_robot(flavor: str, stops_at_once: bool) -> None:
    """Kill the process driving the robot: 5.x stops the walk at once, 4.x by the 3 s dead-man."""
    async with sim_world("a", flavor=flavor, speed=2.0) as (world, sims):
        sim = sims["a"]
        script = (
            "import asyncio\n"
            "from bite.robots.aibo import AiboDriver\n"
            "async def main():\n"
            f"    d = AiboDriver('a', '{sim.host}', speed=2.0, flavor='{flavor}')\n"
            "    await d.start()\n"
            "    d.walk(150, 0, 0)\n"
            "    print('walking', flush=True)\n"
            "    await asyncio.Event().wait()\n"
            "asyncio.run(main())\n"
        )
        proc = await asyncio.create_subprocess_exec(sys.executable, "-c", script, stdout=asyncio.subprocess.PIPE)
        assert proc.stdout is not None
        assert b"walking" in await asyncio.wait_for(proc.stdout.readline(), 20)
        await world_time_passes(world, 0.5)
        assert sim.velocity[0] > 0
        proc.kill()
        await proc.wait()
        killed_at = world.t
        await until(lambda: sim.body.cmd[0] == 0.0)
        stopped_after = world.t - killed_at
        assert stopped_after <= 3.2  # the dead-man's bound, in world time
        if stops_at_once:
            assert stopped_after < 1.0 and not sim.running("walk")
        else:
            assert stopped_after >= 2.5 and sim.counters.deadman_fired == 1
