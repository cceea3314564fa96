"""The monitor: its state folded from events, its server's routes and websocket, no outside assets."""

from __future__ import annotations

import asyncio
import json
import re
from collections.abc import AsyncIterator

import aiohttp
import pytest

from bite.bus import DecisionRecord, Event, Inform, RobotState
from bite.interactions.s1 import Ballot, VoteCall
from bite.monitor import MonitorServer, MonitorState, serve_monitor
from bite.monitor.server import STATIC
from bite.spec import load_team

from conftest import FORMATION

TEAM = load_team(FORMATION, "vote")
ROOT = "bite/formation"


def ev(t: float, key: str, robot: str, message: object = None, kind: str = "message") -> Event:
    return Event(t, key, kind, robot, message)  # type: ignore[arg-type]


def record(robot: str, result: str, instance: str = "get_ready~decide~1") -> DecisionRecord:
    return DecisionRecord(
        sender=robot,
        instance=instance,
        point="get_ready",
        kind="decide",
        protocol="S1",
        subteam="team",
        members=["a", "b", "c"],
        result=result,
        started=100.0,
        ms=3.5,
    )


def mission_events(disagree: bool = False) -> list[Event]:
    """A made-up start of the formation mission: joins, states, a vote, results, a leave."""
    i = "get_ready~decide~1"
    out = [ev(100.0, f"{ROOT}/alive/{r}", r, kind="joined") for r in "abc"]
    for n, r in enumerate("abc"):
        state = RobotState(sender=r, status="running", stack=["get_ready"], pose=[0.0, 600.0 * n, 0.0], seq=1)
        out.append(ev(100.1, f"{ROOT}/robot/{r}/state", r, state))
    out.append(ev(100.2, f"{ROOT}/team/team/{i}/call/a", "a", VoteCall(sender="a", instance=i, candidates=["x", "y"])))
    for r in "bc":
        out.append(ev(100.3, f"{ROOT}/team/team/{i}/ballot/{r}", r, Ballot(sender=r, instance=i, choice="triangle")))
    out.append(ev(100.35, f"{ROOT}/team/team/inform/a", "a", Inform(sender="a", facts={"progress": 10.0})))
    for r in "abc":
        result = "column" if disagree and r == "c" else "triangle"
        out.append(ev(100.4, f"{ROOT}/robot/{r}/decision", r, record(r, result)))
    moved = RobotState(sender="a", status="running", stack=["triangle", "search_t"], pose=[500.0, 0.0, 0.1], seq=2)
    out.append(ev(100.5, f"{ROOT}/robot/a/state", "a", moved))
    out.append(ev(101.0, f"{ROOT}/alive/b", "b", kind="left"))
    return out


def fold(events: list[Event]) -> MonitorState:
    state = MonitorState(TEAM)
    for e in events:
        state.apply(e)
    return state


def test_state_follows_robots_stacks_paths_and_membership() -> None:
    """Stacks, poses and paths per robot; joined and lost from liveliness; stack changes on the timeline."""
    s = fold(mission_events()).snapshot()
    robots = {r["id"]: r for r in s["robots"]}
    assert list(robots) == ["a", "b", "c"] and robots["a"]["color"] == "pink"
    assert robots["a"]["stack"] == ["triangle", "search_t"] and robots["a"]["path"] == [[0.0, 0.0], [500.0, 0.0]]
    assert robots["b"]["alive"] is False and robots["c"]["alive"] is True
    assert robots["a"]["facts"] == {"progress": 10.0}
    stacks = [e["text"] for e in s["timeline"] if e["kind"] == "stack" and e["robot"] == "a"]
    assert stacks == ["get_ready", "triangle > search_t"]
    assert [(m["robot"], m["kind"]) for m in s["membership"]][-1] == ("b", "left")


def test_a_decision_gathers_its_messages_and_each_members_result() -> None:
    """A decision shows protocol, members, who sent what, each committed result, and that they agreed."""
    s = fold(mission_events()).snapshot()
    (d,) = s["decisions"]
    assert (d["protocol"], d["kind"], d["point"], d["subteam"]) == ("S1", "decide", "get_ready", "team")
    assert d["members"] == ["a", "b", "c"] and d["finished"] and d["agreed"] is True
    assert [(m["from"], m["type"], m["step"]) for m in d["messages"]] == [
        ("a", "s1.call", "call"),
        ("b", "s1.ballot", "ballot"),
        ("c", "s1.ballot", "ballot"),
    ]
    assert json.loads(d["messages"][1]["body"]) == {"choice": "triangle"}
    assert {r: v["result"] for r, v in d["results"].items()} == {"a": "triangle", "b": "triangle", "c": "triangle"}
    (done,) = [e for e in s["timeline"] if e["kind"] == "decision"]
    assert done["agreed"] is True and "(agreed)" in done["text"]


def test_a_decision_record_sent_again_after_an_outage_counts_once() -> None:
    """The same member's record arriving twice (a resend) is one decision, with one timeline entry."""
    events = mission_events()
    again = [e for e in events if e.key.endswith("/robot/a/decision")]
    s = fold(events + again).snapshot()
    assert s["totals"]["decisions"] == 3
    assert len([e for e in s["timeline"] if e["kind"] == "decision"]) == 1


def test_a_decision_is_running_until_every_member_committed_and_disagreement_shows() -> None:
    """Before the last member's record the decision runs; different results mark it disagreed."""
    events = mission_events(disagree=True)
    last = max(i for i, e in enumerate(events) if isinstance(e.message, DecisionRecord))
    running = fold(events[:last]).snapshot()["decisions"][0]
    assert running["finished"] is False and running["agreed"] is None
    done = fold(events).snapshot()["decisions"][0]
    assert done["finished"] and done["agreed"] is False


def test_paths_and_timeline_stay_bounded() -> None:
    """A long walk is thinned to the cap, keeping the latest point; the timeline keeps its newest entries."""
    state = MonitorState(TEAM, path_points=100, timeline=50)
    for n in range(1000):
        stack = ["triangle", f"search_t{n % 2}"]
        msg = RobotState(sender="a", status="running", stack=stack, pose=[n * 20.0, 0.0, 0.0], seq=n + 1)
        state.apply(ev(n, f"{ROOT}/robot/a/state", "a", msg))
    path = state.robots["a"].path
    assert len(path) <= 100 and path[0] == [0.0, 0.0] and path[-1] == [999 * 20.0, 0.0]
    assert len(state.timeline) == 50 and state.timeline[-1]["t"] == 999


@pytest.fixture
async def server() -> AsyncIterator[MonitorServer]:
    """A monitor server on a free loopback port with the formation graph."""
    from bite.graphview import graph_svg

    s = MonitorServer(MonitorState(TEAM), graph_svg(TEAM), "127.0.0.1", 0, interval=0.01)
    await s.start()
    try:
        yield s
    finally:
        await s.close()


async def test_server_serves_page_assets_graph_and_state(server: MonitorServer) -> None:
    """/, its script and styles, /graph.svg and /state.json are served from the package."""
    async with aiohttp.ClientSession() as http:
        async with http.get(server.url) as r:
            page = await r.text()
            assert r.status == 200 and "static/monitor.js" in page
        for asset, kind in (("static/monitor.js", "javascript"), ("static/monitor.css", "css")):
            async with http.get(server.url + asset) as r:
                assert r.status == 200 and kind in r.content_type
        async with http.get(server.url + "graph.svg") as r:
            assert r.content_type == "image/svg+xml" and 'id="b-get_ready"' in await r.text()
        async with http.get(server.url + "state.json") as r:
            assert (await r.json())["mission"] == "formation"
        async with http.get(server.url + "static/../server.py") as r:
            assert r.status in (403, 404)


REFS = r"""(?:src|href)=["']([^"']+)|fetch\(["'`]([^"'`]+)|url\(([^)]+)\)|@import\s+["']([^"']+)"""


def test_the_page_loads_nothing_from_outside() -> None:
    """No asset names another host: every src, href, fetch and url() is relative (no CDN)."""
    for f in STATIC.iterdir():
        text = f.read_text()
        refs = re.findall(REFS, text)
        for ref in (x for group in refs for x in group if x):
            assert "//" not in ref, f"{f.name} loads {ref}"
        assert "cdn" not in text.lower(), f.name


async def test_websocket_sends_a_snapshot_and_again_on_change(server: MonitorServer) -> None:
    """A page gets the state on connect and a newer version after the state changes."""
    async with aiohttp.ClientSession() as http, http.ws_connect(server.url + "ws") as ws:
        first = json.loads((await ws.receive(timeout=10)).data)
        assert first["robots"][0]["id"] == "a" and first["decisions"] == []
        for e in mission_events():
            server.state.apply(e)
        server.changed()
        async with asyncio.timeout(10):
            while True:
                snap = json.loads((await ws.receive()).data)
                if snap["decisions"]:
                    break
        assert snap["version"] > first["version"] and snap["decisions"][0]["agreed"] is True


async def test_serve_monitor_takes_any_event_iterator_and_marks_its_end() -> None:
    """serve_monitor consumes an async iterator (as a replay gives) and, when it ends, stays up marked ended."""

    async def replay() -> AsyncIterator[Event]:
        for e in mission_events():
            yield e

    url: asyncio.Future[str] = asyncio.get_running_loop().create_future()
    async with asyncio.TaskGroup() as tg:
        task = tg.create_task(serve_monitor(TEAM, replay(), "127.0.0.1", 0, url.set_result))
        async with aiohttp.ClientSession() as http, http.ws_connect(await url + "ws") as ws:
            async with asyncio.timeout(10):
                while not (snap := json.loads((await ws.receive()).data))["ended"]:
                    pass
        task.cancel()
    assert snap["totals"]["decisions"] == 3 and len(snap["robots"]) == 3


def test_an_interrupt_and_each_members_switch_show_on_the_timeline() -> None:
    """The alarm shows as the detector's interrupt; each ack as that member's switch, with its lag."""
    from bite.bus import AlarmAck, AlarmMessage

    fields = {"instance": "patrol~interrupt", "path": ["patrol"], "epoch": 1, "handler": "regroup", "cause": "b"}
    alarm = AlarmMessage(sender="b", detected_at=100.0, **fields)  # type: ignore[arg-type]
    ack = AlarmAck(sender="a", detected_at=100.0, **fields)  # type: ignore[arg-type]
    key = f"{ROOT}/team/team/patrol~interrupt"
    s = fold([ev(100.001, f"{key}/alarm/b", "b", alarm), ev(100.004, f"{key}/ack/a", "a", ack)]).snapshot()
    notes = [(e["robot"], e["text"]) for e in s["timeline"] if e["kind"] == "interrupt"]
    assert notes == [
        ("b", "interrupt: patrol (entry 1) -> regroup, seen here"),
        ("a", "switched from patrol to regroup on b's alarm (+4.0 ms)"),
    ]
    assert s["decisions"] == []  # an interrupt is not a decision instance
