"""The AIBO camera: Tekkotsu's RawCam/SegCam streams from the simulator, and the adapter's perception."""

from __future__ import annotations

import asyncio
import contextlib
import io
import itertools
import math
import socket
import struct
from collections.abc import AsyncIterator

import numpy as np
import pytest
from PIL import Image, JpegImagePlugin

from bite.robots import KinematicWorld
from bite.robots.aibo import AiboDriver, SimAibo
from bite.robots.aibo.camframe import FrameError, decode_frame, encode_segcam
from bite.robots.aibo.camgeom import CAMERAS, COLORS, MARKER, camera_pose, rgb_to_yuv
from bite.robots.aibo.camrender import Target, palette, render
from bite.robots.aibo.vision import estimate, find_blobs

from aibo_helpers import _opened, block, connect, read_until, until, world_time_passes

MARKERS = {"a": "pink", "b": "blue", "c": "orange"}
ERS7 = CAMERAS["ERS-7"]


@contextlib.asynccontextmanager
async def camera_world(
    poses: dict[str, tuple[float, float, float]], flavor: str = "5.x", speed: float = 4.0
) -> AsyncIterator[tuple[KinematicWorld, dict[str, SimAibo]]]:
    """A running world of simulated AIBOs wearing ``MARKERS``, robot i on <block>.i."""
    world = KinematicWorld(speed=speed)
    b = block()
    sims = {
        r: SimAibo(world, r, f"{b}.{i + 1}", flavor=flavor, startup_delay=0.02, pose=pose, markers=MARKERS)
        for i, (r, pose) in enumerate(poses.items())
    }
    for s in sims.values():
        await s.start()
    async with asyncio.TaskGroup() as tg:
        ticker = tg.create_task(world.run())
        try:
            yield world, sims
        finally:
            ticker.cancel()
            while _opened:  # the raw links connect() opened, closed in this test's loop
                w = _opened.pop()
                w.close()
                with contextlib.suppress(ConnectionError, OSError):
                    await w.wait_closed()
            for s in sims.values():
                await s.close()


async def start_server(host: str, item: str) -> tuple[asyncio.StreamReader, asyncio.StreamWriter, bytes]:
    """``!root "TekkotsuMon" <item>`` on the Controller; the link and the ``load`` announcement."""
    r, w = await connect(host, 10020)
    w.write(f'!root "TekkotsuMon" "{item}"\n'.encode())
    await w.drain()
    text = await read_until(r, b'" \n')
    return r, w, text


class _Udp(asyncio.DatagramProtocol):
    def __init__(self) -> None:
        self.got: asyncio.Queue[bytes] = asyncio.Queue(maxsize=64)

    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
        if not self.got.full():
            self.got.put_nowait(data)


async def udp_frames(host: str, port: int, n: int) -> list[bytes]:
    """``n`` datagrams from a UDP camera server, after Tekkotsu's ``connection request`` handshake."""
    loop = asyncio.get_running_loop()
    transport, proto = await loop.create_datagram_endpoint(_Udp, remote_addr=(host, port))
    try:
        out: list[bytes] = []
        async with asyncio.timeout(10):
            while not out:
                transport.sendto(b"connection request")
                with contextlib.suppress(TimeoutError):
                    out.append(await asyncio.wait_for(proto.got.get(), 0.5))
            while len(out) < n:
                out.append(await proto.got.get())
        return out
    finally:
        transport.close()


def ls(data: bytes, pos: int) -> tuple[str, int]:
    """A LoadSave string read independently of the adapter: u32 length, bytes, NUL."""
    (n,) = struct.unpack_from("<I", data, pos)
    assert data[pos + 4 + n] == 0
    return data[pos + 4 : pos + 4 + n].decode(), pos + 5 + n


def rle_java(data: bytes) -> tuple[np.ndarray, list[tuple[int, int, int]], int]:
    """A SegCam RLE frame decoded with TCPVisionListener's rules, independently of the adapter."""
    kind, pos = ls(data, 0)
    assert kind == "TekkotsuImage"
    _enc, _comp, w, h, _ts, number = struct.unpack_from("<iiIIII", data, pos)
    pos += 24
    assert ls(data, pos)[0] == "FbkImage"
    pos = ls(data, pos)[1] + 16
    kind, pos = ls(data, pos)
    assert kind == "RLEImage"
    (runs,) = struct.unpack_from("<I", data, pos)
    pos += 4
    image = np.zeros((h, w), np.uint8)
    row = col = 0
    for _ in range(runs):
        c, x, width = struct.unpack_from("<Bhh", data, pos)
        pos += 5
        assert x >= col and x + width <= w, "the Java reader drops the connection here"
        image[row, x : x + width] = c
        col = x + width
        if col == w:
            row, col = row + 1, 0
    assert row == h
    (n,) = struct.unpack_from("<I", data, pos)
    table = [tuple(data[pos + 4 + 3 * i : pos + 7 + 3 * i]) for i in range(n)]
    assert pos + 4 + 3 * n == len(data)
    return image, table, number  # type: ignore[return-value]


def test_segcam_rle_frame_is_byte_exact() -> None:
    """A 6x2 index image encodes to the very bytes of Tekkotsu's SegCam RLE layout (header, runs, table)."""
    image = np.array([[0, 5, 5, 0, 0, 0], [6, 6, 0, 0, 0, 4]], np.uint8)
    data = encode_segcam(image, palette(), layer=4, ts=123456, frame=0x1234)
    want = (
        b"\x0d\0\0\0TekkotsuImage\0" + struct.pack("<iiIIII", 1, 1, 6, 2, 123456, 0x1234)
        + b"\x08\0\0\0FbkImage\0" + struct.pack("<IIII", 6, 2, 4, 0) + b"\x08\0\0\0RLEImage\0"
        + struct.pack("<I", 4) + struct.pack("<BhhBhhBhhBhh", 5, 1, 2, 0, 3, 3, 6, 0, 2, 4, 5, 1)
        + struct.pack("<I", 7) + bytes.fromhex("808080a798746cbf49bca60deb7f34eb63a3789ed0")
    )  # fmt: skip
    assert data == want and len(data) == 133
    frame, used = decode_frame(data)
    assert used == 133 and (frame.indices == image).all() and frame.colors == palette()


async def test_rawcam_jpeg_decodes_with_pillow_and_with_the_adapter() -> None:
    """RawCam over UDP: the announced load line, a 104x80 4:2:0 JPEG at byte 89 whose raw YCbCr are the camera's YUV."""
    async with camera_world({"a": (0, 0, 0), "b": (700, 0, 0)}) as (_world, sims):
        _r, _w, text = await start_server(sims["a"].host, "RawCam")
        assert b'load\norg.tekkotsu.mon.VisionGUI\nRawVisionGUI\n10011\n"raw" "10011" "udp" \n' in text
        data = (await udp_frames(sims["a"].host, 10011, 2))[-1]
    kind, pos = ls(data, 0)
    enc, comp, w, h = struct.unpack_from("<iiII", data, pos)
    assert (kind, enc, comp, w, h) == ("TekkotsuImage", 0, 1, 104, 80)
    assert ls(data, 42)[0] == "FbkImage" and struct.unpack_from("<IIII", data, 55) == (104, 80, 3, 0)
    assert ls(data, 71)[0] == "JPEGColor"
    (n,) = struct.unpack_from("<I", data, 85)
    assert data[89:91] == b"\xff\xd8" and len(data) == 89 + n
    img = Image.open(io.BytesIO(data[89:]))
    assert JpegImagePlugin.get_sampling(img) == 2  # 4:2:0
    img.draft("YCbCr", img.size)
    pillow = np.asarray(img)
    assert img.mode == "YCbCr" and pillow.shape == (80, 104, 3)
    blue = np.array(rgb_to_yuv(*COLORS["blue"][1]))
    centre = pillow[58:68, 46:58].reshape(-1, 3).astype(int)  # b's band: ahead, below the horizon
    assert np.abs(centre - blue).max() <= 12
    assert np.abs(pillow[5, 5].astype(int) - 128).max() <= 3  # background: grey, neutral chroma
    frame, used = decode_frame(data)
    assert used == len(data) and frame.jpeg and frame.yuv is not None
    assert (frame.yuv == pillow).all() and (frame.width, frame.height, frame.layer) == (104, 80, 3)


async def test_segcam_frames_decode_with_an_independent_reader_and_the_adapter() -> None:
    """SegCam RLE over UDP decodes the same with a Java-rules reader and the adapter; blue sits where b projects."""
    async with camera_world({"a": (0, 0, 0), "b": (900, 200, 0)}) as (_world, sims):
        _r, _w, text = await start_server(sims["a"].host, "SegCam")
        assert b'SegVisionGUI\n10012\n"rle" "10012" "udp" \n' in text
        frames = await udp_frames(sims["a"].host, 10012, 3)
    numbers = []
    for data in frames:
        image, table, number = rle_java(data)
        numbers.append(number)
        frame, _ = decode_frame(data)
        assert frame.indices is not None and (frame.indices == image).all() and frame.colors == table
    assert numbers == sorted(numbers) and len(set(numbers)) == 3
    blue = COLORS["blue"][0]
    _, xs = np.nonzero(image == blue)
    pose = camera_pose(ERS7, 0.0, 0.0, 0.0)
    q = pose.project((900, 200, (MARKER.top + MARKER.bottom) / 2 - ERS7.floor), 208)  # b's axis
    assert q is not None and len(xs) > 100
    assert abs(xs.mean() - q[0]) < 2 and xs.min() > 0 and set(np.unique(image)) == {0, blue}


@pytest.mark.parametrize(("distance", "bearing", "head"), [
    (800, 0.0, (0.0, 0.0, 0.0)), (1200, 0.3, (0.0, 0.2, 0.0)), (2500, -0.2, (0.0, 0.0, 0.0)),
    (600, 1.2, (0.0, 1.3, 0.0)), (1500, -0.9, (-0.2, -1.0, 0.1)), (1000, 0.1, (-0.1, 0.0, 0.15)),
])  # fmt: skip
def test_blobs_on_rendered_frames_give_bearing_and_distance(
    distance: float, bearing: float, head: tuple[float, float, float]
) -> None:
    """A teammate rendered at a known place is found within 0.5 degree and 5 % (encode, decode, blob, estimate)."""
    w, h = ERS7.layer_size(1)
    img = render(ERS7, head, [Target(distance * math.cos(bearing), distance * math.sin(bearing), 5)], w, h)
    frame, _ = decode_frame(encode_segcam(img, palette(), layer=4, ts=0, frame=1))
    assert frame.indices is not None
    blob = find_blobs(frame.indices, [5])[5]
    est = estimate(blob, ERS7, head, w)
    assert est is not None
    assert abs(math.degrees(est.bearing - bearing)) < 0.5
    assert abs(est.distance - distance) / distance < 0.05


def test_a_teammate_behind_another_is_still_found_and_ranged() -> None:
    """The band of a teammate straight behind a nearer one shows above it; it is ranged by its uncut width."""
    w, h = ERS7.layer_size(1)
    img = render(ERS7, (0.0, 0.0, 0.0), [Target(600, 0, 5), Target(1000, 0, 6)], w, h)
    blobs = find_blobs(img, [5, 6])
    near, far = estimate(blobs[5], ERS7, (0, 0, 0), w), estimate(blobs[6], ERS7, (0, 0, 0), w)
    assert blobs[6].cut == {"bottom"} and blobs[5].cut == {"bottom"}  # by the near band; by the border
    assert near is not None and far is not None
    assert far.method == "width" and abs(far.distance - 1000) < 50 and abs(near.distance - 600) < 30
    assert abs(far.bearing) < 0.01 and abs(near.bearing) < 0.01


def test_nothing_is_reported_for_a_sliver_at_the_border() -> None:
    """A teammate mostly outside the field of view gives no sighting rather than a wrong one."""
    w, h = ERS7.layer_size(1)
    cam = camera_pose(ERS7, 0.0, 0.0, 0.0).p[0]
    edge = ERS7.hfov / 2 + math.asin(MARKER.radius / 1000) * 0.6  # from the camera: most of the band outside
    img = render(ERS7, (0.0, 0.0, 0.0), [Target(cam + 1000 * math.cos(edge), 1000 * math.sin(edge), 5)], w, h)
    blob = find_blobs(img, [5], min_area=1).get(5)
    assert blob is not None and "left" in blob.cut
    assert estimate(blob, ERS7, (0, 0, 0), w) is None


@pytest.mark.parametrize(("flavor", "camera"), [("5.x", "seg"), ("4.x", "seg"), ("5.x", "raw")])
async def test_the_adapter_sees_teammates_through_the_camera_as_ground_truth_has_them(flavor: str, camera: str) -> None:
    """AiboDriver(perception='camera') starts the camera from the menu and reports what the world has, within error."""
    poses = {"a": (0.0, 0.0, 0.0), "b": (900.0, 300.0, 0.0), "c": (1400.0, -350.0, 0.0)}
    async with camera_world(poses, flavor=flavor) as (world, sims):
        d = AiboDriver("a", sims["a"].host, speed=world.speed, flavor=flavor, markers=MARKERS, camera=camera)
        await d.start()
        try:
            kind = "seg" if camera == "seg" else "raw"
            assert sims["a"].camera.running(kind)
            async with asyncio.timeout(10):
                while len((r := await d.next_reading()).seen) < 2:
                    pass
            truth = {s.robot: s for s in world.sightings("a")}
            tolerance = 0.05 if camera == "seg" else 0.12  # RawCam's chroma is 52x40: coarser blobs
            for s in r.seen:
                assert abs(s.bearing - truth[s.robot].bearing) < math.radians(1.5)
                assert abs(s.distance - truth[s.robot].distance) < tolerance * truth[s.robot].distance
            assert d.vision is not None and d.vision.stats.frames > 0 and d.vision.stats.garbled == 0
        finally:
            await d.close()
        await until(lambda: not sims["a"].camera.running(kind))  # the adapter leaves it as it found it


async def test_a_second_udp_client_gets_nothing_and_select_stops_with_close() -> None:
    """One UDP client per server; ``!select #SegCam`` stops it, announces close and sends CloseConnection."""
    async with camera_world({"a": (0, 0, 0), "b": (800, 0, 0)}) as (_world, sims):
        host = sims["a"].host
        r, w = await connect(host, 10020)
        w.write(b"!select SegCam\n")
        await read_until(r, b'"udp" \n')
        loop = asyncio.get_running_loop()
        first, p1 = await loop.create_datagram_endpoint(_Udp, remote_addr=(host, 10012))
        second, p2 = await loop.create_datagram_endpoint(_Udp, remote_addr=(host, 10012))
        try:
            first.sendto(b"connection request")
            await asyncio.wait_for(p1.got.get(), 5)
            second.sendto(b"connection request")
            await until(lambda: sims["a"].camera.counters.refused > 0)
            w.write(b"!select #SegCam\n")
            assert b"close\nSegVisionGUI\n" in await read_until(r, b"close\nSegVisionGUI\n")
            async with asyncio.timeout(5):
                while await p1.got.get() != b"\x0f\0\0\0CloseConnection\0":
                    pass
            assert p2.got.empty() and not sims["a"].camera.running("seg")
        finally:
            first.close()
            second.close()


async def test_a_slow_tcp_client_gets_recent_frames_with_gaps_not_a_backlog() -> None:
    """Over TCP a client that stops reading finds, when it reads again, frame-number gaps and fresh frames."""
    async with camera_world({"a": (0, 0, 0), "b": (800, 0, 0)}) as (world, sims):
        r, w = await connect(sims["a"].host, 10020)
        w.write(b"!set vision.segcam.transport=tcp\n!root TekkotsuMon SegCam\n")
        assert b'"tcp" \n' in await read_until(r, b'"tcp" \n')
        sock = socket.socket()
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
        sock.setblocking(False)
        loop = asyncio.get_running_loop()
        try:
            await loop.sock_connect(sock, (sims["a"].host, 10012))
            await world_time_passes(world, 3.0)  # not reading: about 90 frames are captured meanwhile
            now_ms = (world.t - sims["a"].camera._boot) * 1000
            buf, frames = bytearray(), []
            async with asyncio.timeout(10):
                while not frames or frames[-1].timestamp < now_ms:
                    buf += await loop.sock_recv(sock, 65536)
                    while True:
                        try:
                            f, used = decode_frame(bytes(buf))
                        except FrameError:
                            break
                        del buf[:used]
                        frames.append(f)
            numbers = [f.number for f in frames]
            assert numbers == sorted(numbers)
            assert any(b - a > 1 for a, b in itertools.pairwise(numbers))
            assert sims["a"].camera.counters.dropped["seg"] > 0
            assert len(frames) < 40  # what was waiting when reading resumed: a few frames, not 90
        finally:
            sock.close()


@pytest.mark.slow
async def test_the_formation_completes_on_camera_perception(monkeypatch: pytest.MonkeyPatch) -> None:
    """The formation example runs to the end with every robot seeing its teammates through SegCam only."""
    from bite import team as team_mod
    from bite.robots.aibo import SimFleet
    from bite.spec import load_team

    from conftest import FORMATION

    fleets: list[SimFleet] = []
    truth_clients: list[str] = []

    def keep(*args: object, **kw: object) -> SimFleet:
        fleet = SimFleet(*args, **kw)  # type: ignore[arg-type]
        for robot, sim in fleet.sims.items():
            port = sim._ports["perception"]
            hold = port.handler

            def counted(r: object, w: object, robot: str = robot, hold: object = hold) -> object:
                truth_clients.append(robot)
                return hold(r, w)  # type: ignore[operator]

            port.handler = counted
        fleets.append(fleet)
        return fleet

    import bite.robots.aibo.fleet as fleet_mod  # the aibo driver's fleet builds its SimFleet from there

    monkeypatch.setattr(fleet_mod, "SimFleet", keep)
    team = load_team(FORMATION, "1")
    async with asyncio.timeout(120):
        report = await team_mod.run_team(team, team_mod.team_config(team, speed=10.0))
    assert report.ok, [r.error for r in report.reports]
    walked = {r: round(report.distance(r)) for r in team.robots}  # mm: followers walk 4-6 m, a still robot 0
    assert report.world is not None and all(d > 3000 for d in walked.values()), walked
    (fleet,) = fleets
    assert fleet.markers == {"a": "pink", "b": "blue", "c": "yellow"}  # the spec's colours
    for sim in fleet.sims.values():
        assert sim.camera.counters.sent["seg"] > 100 and sim.camera.running("seg") is False
    assert truth_clients == []  # nobody connected to the ground-truth feed
    assert report.extra("formation_error.mean") is not None


async def test_the_adapter_restarts_a_camera_stream_that_went_silent() -> None:
    """When the SegCam server stops under it, the adapter notices the silence and starts it again."""
    async with camera_world({"a": (0.0, 0.0, 0.0), "b": (800.0, 0.0, 0.0)}) as (world, sims):
        d = AiboDriver("a", sims["a"].host, speed=world.speed, markers=MARKERS)
        await d.start()
        try:
            assert d.vision is not None
            await until(lambda: d.vision is not None and d.vision.stats.frames > 5)
            await sims["a"].camera.toggle("seg")  # someone stops the server
            assert not sims["a"].camera.running("seg")
            await until(lambda: d.stats.camera_restarts >= 1 and sims["a"].camera.running("seg"))
            before = d.vision.stats.frames
            await until(lambda: d.vision is not None and d.vision.stats.frames > before + 5)
            r = await d.next_reading()
            assert [s.robot for s in r.seen] == ["b"]
        finally:
            await d.close()


def test_marker_colors_keep_known_spec_colours_and_give_spares() -> None:
    """Robots keep a spec colour the camera knows; the others get unused default.col colours in order."""
    from bite.errors import BiteError
    from bite.robots.aibo import marker_colors

    got = marker_colors(["a", "b", "c", "d"], {"a": "blue", "b": None, "c": "purple", "d": "pink"})
    assert got == {"a": "blue", "d": "pink", "b": "orange", "c": "yellow"}
    with pytest.raises(BiteError, match="perception"):
        AiboDriver("a", "127.0.0.1", perception="radar")
