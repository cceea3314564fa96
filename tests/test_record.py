"""MCAP recordings: a real mission through a recording, read back by bite and by the mcap package."""

from __future__ import annotations

import asyncio
import itertools
import json
import math
import shutil
import subprocess
import sys
from collections.abc import AsyncIterator
from dataclasses import dataclass
from pathlib import Path

import pytest
from mcap.reader import make_reader
from typer.testing import CliRunner

from bite.bus import DecisionRecord, Event, Inform, Message, RobotState, declared
from bite.errors import RecordError
from bite.interactions import load_builtins
from bite.interactions.s1 import Ballot
from bite.record import (
    FACT,
    POSE,
    Recorder,
    Recording,
    inspect_recording,
    is_complete,
    read_events,
    record,
    replay_events,
)
from bite.record.channels import fact_schema, membership_schema, message_schema, pose_schema
from bite.record.live import record_team
from bite.spec import load_team
from bite.team.runner import TeamReport, team_config
from bite_cli.main import app

from conftest import FORMATION

GUARD = 60.0  # hang guard for the whole run, not a performance bound


@dataclass
class Recorded:
    """One mission run live with a recorder beside it."""

    path: Path
    report: TeamReport
    counts: dict[str, int]


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> Recorded:
    """The formation mission in its ``vote`` configuration, in-process on real Zenoh, recorded."""
    path = tmp_path_factory.mktemp("rec") / "formation.mcap"
    team = load_team(FORMATION, "vote")

    async def run() -> tuple[TeamReport, dict[str, int]]:
        async with asyncio.timeout(GUARD):
            cfg = team_config(team, speed=20.0, driver={"kind": "kinematic"})
            report, rec = await record_team(team, path, template=cfg)
        return report, rec.counts

    report, counts = asyncio.run(run())
    return Recorded(path, report, counts)


@pytest.mark.slow
def test_the_inspection_of_a_recorded_mission_matches_the_live_summary(recorded: Recorded) -> None:
    """Decisions per robot, messages by type (per robot too), statuses and final stats agree with the run."""
    report = recorded.report
    assert report.ok, [r.error for r in report.reports]
    ins = inspect_recording(recorded.path)
    assert ins.mission == "formation" and not ins.truncated and ins.skipped == 0
    assert list(ins.robots) == [r.robot for r in report.reports]
    for r in report.reports:
        seen = ins.robots[r.robot]
        assert (seen.status, seen.decisions) == ("done", r.stats.decisions)
        assert seen.sent == r.stats.by_kind
        assert seen.stats is not None and seen.stats.decisions == r.stats.decisions
        assert seen.stats.messages == r.stats.messages
    assert ins.messages == report.kinds()
    assert {"s1.call", "s1.ballot", "s1.result", "s3.done"} <= set(ins.messages)
    assert len(ins.decisions) == report.reports[0].stats.decisions
    assert all(d.complete and d.agreed and not d.fallback for d in ins.decisions)
    assert {d.protocol for d in ins.decisions} == {"S1", "SF2", "S3"}
    column = next(d for d in ins.decisions if d.point == "line_walk")
    assert set(column.results.values()) == {"a=lead_c,b=follow_1,c=follow_2"}
    assert [e for _, _, e in ins.memberships].count("joined") == len(report.reports)
    assert ins.mission_s is not None and 0 < ins.mission_s <= ins.span_s
    assert all(d.slowest_ms > 0 for d in ins.decisions)


@pytest.mark.slow
def test_events_read_back_decode_into_the_wire_structs(recorded: Recorded) -> None:
    """read_events yields every recorded state, decision, message and membership as the Tap's Event."""
    events = list(read_events(recorded.path))
    derived = {POSE, FACT}
    assert len(events) == sum(n for topic, n in recorded.counts.items() if topic not in derived)
    assert all(a.t <= b.t for a, b in itertools.pairwise(events))  # arrival order
    states = [e for e in events if isinstance(e.message, RobotState)]
    decisions = [e for e in events if isinstance(e.message, DecisionRecord)]
    assert len(states) == recorded.counts["/state"] and len(decisions) == recorded.counts["/decision"]
    assert all(e.key.split("/")[:5] == ["bite", "formation", "robot", e.robot, "state"] for e in states)
    ballots = [e for e in events if isinstance(e.message, Ballot)]
    assert ballots and all(e.key.endswith(f"/{e.message.sender}") and e.message.choice for e in ballots)
    assert any(isinstance(e.message, Inform) and "progress" in e.message.facts for e in events)
    assert {(e.kind, e.robot) for e in events if e.message is None} >= {("joined", r) for r in "abc"}


@pytest.mark.slow
def test_channels_carry_json_schemas_and_the_mcap_reader_reads_every_message(recorded: Recorded) -> None:
    """Every channel is JSON with a jsonschema schema; the mcap package's own reader decodes every message."""
    with recorded.path.open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        assert reader.get_header().profile == "bite"
        topics = {ch.topic: ch for ch in summary.channels.values()}
        assert {"/state", "/decision", "/inform", "/membership", "/pose", "/protocol/s1.ballot"} <= set(topics)
        for ch in summary.channels.values():
            schema = summary.schemas[ch.schema_id]
            assert (ch.message_encoding, schema.encoding) == ("json", "jsonschema")
            doc = json.loads(schema.data)
            assert doc["type"] == "object" and "$ref" not in json.dumps(doc) and _untyped(doc) == []
        pose = json.loads(summary.schemas[topics["/pose"].schema_id].data)
        assert {k: v["type"] for k, v in pose["properties"].items() if k != "robot"} == dict.fromkeys(
            ("x", "y", "heading"), "number"
        )
        counted: dict[str, int] = {}
        for _schema, channel, message in reader.iter_messages():
            body = json.loads(message.data)
            assert isinstance(body, dict) and message.log_time > 0
            if channel.topic == "/pose":
                assert all(isinstance(body[k], float | int) for k in ("x", "y", "heading"))
            counted[channel.topic] = counted.get(channel.topic, 0) + 1
    assert counted == recorded.counts
    assert summary.statistics.message_count == sum(recorded.counts.values())


@pytest.mark.slow
def test_bite_inspect_prints_decisions_and_counts_and_json(recorded: Recorded) -> None:
    """`bite inspect` shows every decision with its agreement and the counts; --json carries the same."""
    text = CliRunner().invoke(app, ["inspect", str(recorded.path)])
    assert text.exit_code == 0, text.output
    assert "decisions (7, 7 agreed)" in text.output and "line_walk" in text.output and "s1.ballot" in text.output
    out = CliRunner().invoke(app, ["inspect", str(recorded.path), "--json"])
    assert out.exit_code == 0, out.output
    data = json.loads(out.output)
    assert data["agreed"] == 7 and data["messages"] == recorded.report.kinds()
    assert [r["decisions"] for r in data["robots"]] == [7, 7, 7]


@pytest.mark.slow
def test_bite_inspect_in_a_fresh_process_decodes_every_protocol_message(recorded: Recorded) -> None:
    """A process that ran no team (no protocol imported yet) still decodes every recorded message."""
    done = subprocess.run(
        [sys.executable, "-m", "bite_cli.main", "inspect", str(recorded.path), "--json"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert done.returncode == 0, done.stderr
    data = json.loads(done.stdout)
    assert data["skipped"] == 0 and data["messages"] == recorded.report.kinds()


def _events(n: int, step: float) -> list[Event]:
    t0 = 1_700_000_000.0
    return [
        Event(t0 + i * step, "bite/m/robot/a/state", "message", "a", RobotState(sender="a", status="running", seq=i))
        for i in range(n)
    ]


def test_fact_changes_are_recorded_on_their_own_channel(tmp_path: Path) -> None:
    """Recorder.fact writes /fact messages that Recording.facts and the mcap reader both read back."""
    path = tmp_path / "facts.mcap"
    with Recorder(path, mission="m") as rec:
        rec.fact("a", "progress", 12.5, t=1_700_000_000.0)
        rec.fact("b", "ready", True, t=1_700_000_001.0)
        rec.fact("b", "laps", 3, t=1_700_000_001.5)
        rec.fact("c", "color", "pink", t=1_700_000_001.7)
        rec.write(Event(1_700_000_002.0, "bite/m/alive/a", "left", "a"))
    with Recording(path) as r:
        facts = [(f.robot, f.name, f.value, type(f.value)) for f in r.facts()]
        assert [e.kind for e in r.events()] == ["left"]
    assert facts == [
        ("a", "progress", 12.5, float),
        ("b", "ready", True, bool),
        ("b", "laps", 3, int),
        ("c", "color", "pink", str),
    ]
    with path.open("rb") as f:
        read = [(ch.topic, json.loads(m.data)) for _, ch, m in make_reader(f).iter_messages()]
    assert [t for t, _ in read] == ["/fact"] * 4 + ["/membership"]
    assert [body["value"] for _, body in read[:4]] == [12.5, 1.0, 3.0, 0.0]  # plottable as numbers
    rec.fact("a", "late", 1)  # after close: counted, not written
    assert rec.late == 1


def _untyped(node: object, where: str = "") -> list[str]:
    """Paths of schema fields that have no single ``type`` string."""
    if not isinstance(node, dict):
        return []
    bad = [] if isinstance(node.get("type"), str) else [where or "(root)"]
    for name, sub in node.get("properties", {}).items():
        bad += _untyped(sub, f"{where}.{name}")
    if isinstance(node.get("items"), dict):
        bad += _untyped(node["items"], f"{where}[]")
    if isinstance(node.get("additionalProperties"), dict):
        bad += _untyped(node["additionalProperties"], f"{where}{{}}")
    return bad


def test_every_schema_field_has_one_type() -> None:
    """Each channel's schema types every field once (no $ref, no unions), as viewers need to list fields."""
    load_builtins()
    schemas = {t.__name__: message_schema(t) for t in declared().values() if t.__module__.startswith("bite.")}
    schemas.update(membership=membership_schema(), pose=pose_schema(), fact=fact_schema())
    assert {"RobotState", "DecisionRecord", "Inform", "Ballot", "Bid", "Done"} <= set(schemas)
    bad = {name: _untyped(s) for name, s in schemas.items() if _untyped(s)}
    assert bad == {}
    state = schemas["RobotState"]["properties"]
    assert state["stats"]["type"] == "object" and state["stats"]["properties"]["decisions"]["type"] == "integer"
    assert state["t"] == {"enum": ["state"], "type": "string"}
    assert {"key", "robot"} <= set(schemas["Ballot"]["required"])


async def test_replay_paces_by_the_recorded_times(tmp_path: Path) -> None:
    """replay_events delivers the events in order, no faster than the recorded span over the speed."""
    path = tmp_path / "paced.mcap"
    with Recorder(path) as rec:
        for ev in _events(5, 0.25):
            rec.write(ev)
    loop = asyncio.get_running_loop()
    t0 = loop.time()
    got = [ev async for ev in replay_events(path, speed=10.0)]
    elapsed = loop.time() - t0
    assert [e.message.seq for e in got if isinstance(e.message, RobotState)] == [0, 1, 2, 3, 4]
    assert elapsed >= 1.0 / 10.0 * 0.9  # a lower bound only: pacing never delivers early
    assert len([ev async for ev in replay_events(path, speed=math.inf)]) == 5
    with pytest.raises(ValueError, match="positive"):
        _ = [ev async for ev in replay_events(path, speed=0)]


async def test_cancelling_record_closes_the_file_with_its_summary(tmp_path: Path) -> None:
    """Ctrl-C (cancellation) in the middle of record() still leaves a complete, seekable file."""
    path = tmp_path / "cancelled.mcap"
    written = asyncio.Event()
    forever = asyncio.Event()

    async def stream() -> AsyncIterator[Event]:
        for ev in _events(3, 0.1):
            yield ev
        written.set()
        await forever.wait()  # the stream never ends by itself, like a tap's
        yield _events(1, 0.1)[0]

    async with asyncio.TaskGroup() as tg:
        task = tg.create_task(record(stream(), path, mission="m"))
        async with asyncio.timeout(10):
            await written.wait()
        task.cancel()
    with path.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and summary.statistics is not None
    assert summary.statistics.message_count == 3  # every event the recorder had taken
    with Recording(path) as r:
        assert r.mission == "m" and len(list(r.events())) == 3 and not r.truncated


class Clash(Message, frozen=True, kw_only=True, tag="test.clash"):
    """A message type with a field the recording reserves."""

    key: str


def test_a_message_type_that_clashes_is_refused_and_the_rest_recorded(tmp_path: Path) -> None:
    """A message with its own ``key`` field is counted as refused; the recording goes on."""
    path = tmp_path / "clash.mcap"
    with Recorder(path) as rec:
        rec.write(Event(1_700_000_000.0, "bite/m/team/t/i/s/a", "message", "a", Clash(sender="a", key="k")))
        rec.write(_events(1, 0.1)[0])
    assert rec.refused == 1 and rec.counts == {"/state": 1}
    with pytest.raises(RecordError, match="reserve"):
        message_schema(Clash)


def test_a_recording_whose_writer_died_reads_up_to_its_last_chunk(tmp_path: Path) -> None:
    """A file copied before close (no summary) still gives the flushed events, and says it is truncated."""
    path, copy = tmp_path / "live.mcap", tmp_path / "killed.mcap"
    rec = Recorder(path).open()
    for ev in _events(3, 0.1):
        rec.write(ev)
    rec.flush()
    rec.write(_events(1, 0.1)[0])  # still in the open chunk: lost with the writer
    shutil.copy(path, copy)
    rec.close()
    with Recording(copy) as r:
        assert len(list(r.events())) == 3 and r.truncated
    assert len(list(read_events(path))) == 4
    assert is_complete(path) and not is_complete(copy)  # what bite run's stop message reports


USER_PROTOCOL = """from bite.bus import Message
from bite.interactions.base import single_step
from bite.kernel import DecideResult
from bite import Step


class Nudge(Message, frozen=True, kw_only=True, tag="insp.nudge"):
    choice: str


class Pick(Step):
    async def run(self) -> None:
        self.ctx.result = DecideResult(self.ctx.choices[0])


PICK = single_step("PICK", "decide", Pick, talks=False, doc="the first choice")
"""


def test_bite_inspect_counts_a_user_protocols_messages_by_tag_and_decodes_them_given_the_spec(tmp_path: Path) -> None:
    """A fresh `bite inspect` has no class for a user protocol's message: it counts it by tag
    (so its total agrees with what the agents sent) and marks it undecoded; with --spec it
    imports the spec's protocols, as the agents do, and decodes it."""
    (tmp_path / "insp_protocols.py").write_text(USER_PROTOCOL)
    spec = tmp_path / "s.yaml"
    spec.write_text(
        "mission: m\nrobots: [{id: a}, {id: b}]\nstart: s\n"
        "behaviors:\n  s: {team: true, next: [x, y], decide: 'insp_protocols:PICK'}\n  x: {}\n  y: {}\n"
    )
    load_team(spec)  # imports insp_protocols here: this process can write its message
    nudge = declared()["insp.nudge"]
    path = tmp_path / "user.mcap"
    with Recorder(path, mission="m") as rec:
        for i, r in enumerate("ab"):
            rec.write(Event(1.0 + i, f"bite/m/team/x/{r}", "message", r, nudge(sender=r, choice="x")))  # type: ignore[call-arg]
        rec.write(Event(3.0, "bite/m/team/x/a", "message", "a", Inform(sender="a", facts={"f": 1.0})))

    def inspect(*extra: str) -> dict[str, object]:
        done = subprocess.run(
            [sys.executable, "-m", "bite_cli.main", "inspect", str(path), "--json", *extra],
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert done.returncode == 0, done.stderr
        return json.loads(done.stdout)  # type: ignore[no-any-return]

    blind = inspect()
    assert blind["messages"] == {"inform": 1, "insp.nudge": 2} and blind["undecoded"] == {"insp.nudge": 2}
    assert blind["skipped"] == 0
    seeing = inspect("--spec", str(spec))
    assert seeing["messages"] == {"inform": 1, "insp.nudge": 2} and seeing["undecoded"] == {}


def test_what_is_not_a_recording_is_refused(tmp_path: Path) -> None:
    """Not an MCAP file, or a missing one: RecordError, and `bite inspect` exits 2 naming the file."""
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"this is not mcap at all")
    with pytest.raises(RecordError, match="not an MCAP file"):
        list(read_events(junk))
    with pytest.raises(RecordError, match="cannot read"):
        list(read_events(tmp_path / "missing.mcap"))
    result = CliRunner().invoke(app, ["inspect", str(junk)])
    assert result.exit_code == 2 and "junk.mcap" in result.output
    with pytest.raises(RecordError, match="cannot write"):
        Recorder(tmp_path / "no" / "such" / "dir.mcap").open()


async def test_a_recording_replays_into_the_monitor(tmp_path: Path) -> None:
    """bite replay's pipeline: a recorded mission fed to the monitor shows its robots and agreed decisions."""
    import json

    import aiohttp

    from bite.monitor import serve_monitor

    team = load_team(FORMATION)
    path = tmp_path / "run.mcap"
    async with asyncio.timeout(GUARD):
        report, _ = await record_team(team, path, template=team_config(team, speed=20.0, driver={"kind": "kinematic"}))
    assert report.ok
    url: asyncio.Future[str] = asyncio.get_running_loop().create_future()
    async with asyncio.TaskGroup() as tg:
        task = tg.create_task(serve_monitor(team, replay_events(path, 50.0), "127.0.0.1", 0, url.set_result))
        async with aiohttp.ClientSession() as http, http.ws_connect(await url + "ws") as ws:
            async with asyncio.timeout(GUARD):
                while not (snap := json.loads((await ws.receive()).data))["ended"]:
                    pass
        task.cancel()
    assert sorted(r["id"] for r in snap["robots"]) == ["a", "b", "c"]
    decisions = snap["decisions"]
    assert len(decisions) == 7 and all(d["agreed"] for d in decisions)


def test_an_agents_own_recording_holds_its_last_decision_and_final_state(tmp_path: Path) -> None:
    """bite-agent --record: the recording runs until this robot's final state is out, so it holds
    the mission's last decision and its own end (it stopped with the mission's work before)."""
    from bite.bus import Router, free_port

    rec = tmp_path / "a.mcap"
    with Router((f"tcp/127.0.0.1:{free_port()}",)) as router:
        base = [sys.executable, "-m", "bite_cli.agent", "--spec", str(FORMATION), "--connect", router.endpoints[0]]
        base += ["--speed", "20", "--log-level", "warning"]
        agents = [
            subprocess.Popen(
                [*base, "--robot", r, *(["--record", str(rec)] if r == "a" else [])], stderr=subprocess.PIPE
            )
            for r in ("a", "b", "c")
        ]
        try:
            codes = [p.wait(GUARD) for p in agents]
        finally:
            for p in agents:
                if p.poll() is None:
                    p.kill()
                    p.wait()
                if p.stderr is not None:
                    p.stderr.close()
    assert codes == [0, 0, 0]
    ins = inspect_recording(rec)
    assert ins.robots["a"].status == "done" and ins.mission_s is not None
    assert len(ins.decisions) == 7 and any(d.instance == "column~terminate~1" for d in ins.decisions)
