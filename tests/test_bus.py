"""The bus: key expressions, strict codec, and real Zenoh sessions through a loopback router."""

from __future__ import annotations

import asyncio
from functools import partial
from typing import Any

import pytest
import structlog
import zenoh

from bite.bus import Bus, BusConfig, BusEvents, Codec, DecisionRecord, Inform, Keys, chunk
from bite.bus.keyexpr import TeamKey
from bite.bus.own import OwnSession
from bite.bus.publishers import Heard
from bite.errors import WireError
from bite.interactions.s1 import Ballot
from bite.interactions.s3 import Done
from bite.kernel import MembersChanged

from aibo_helpers import until
from conftest import raw_session


def test_keys_are_scoped_and_canonical() -> None:
    """Keys follow the scheme, end in the sender's id, and are made valid chunks."""
    k = Keys("formation")
    assert k.step("team", "walk_t~allocate~1", "s1.call", "a") == "bite/formation/team/team/walk_t~allocate~1/s1.call/a"
    assert k.inform("b+c", "b") == "bite/formation/team/b+c/inform/b"
    assert k.alive("a") == "bite/formation/alive/a" and k.state("a") == "bite/formation/robot/a/state/team"
    assert chunk("a/b*c?d#e$") == "a-b-c-d-e-"
    parsed = k.parse_team("bite/formation/team/team/x~decide~2/s1.ballot/c")
    assert parsed is not None and (parsed.instance, parsed.robot) == ("x~decide~2", "c")
    assert k.parse_team("bite/formation/team/oops") is None


def test_codec_round_trip_and_strict_decoding() -> None:
    """Messages round-trip; oversized, malformed and unknown payloads raise WireError."""
    c = Codec(max_bytes=256)
    msg = Ballot(sender="a", instance="i", choice="x")
    assert c.decode(c.encode(msg)) == msg
    with pytest.raises(WireError, match="exceeds the cap"):
        c.decode(b"\x00" * 300)
    with pytest.raises(WireError, match="malformed"):
        c.decode(b"\xc1garbage")
    with pytest.raises(WireError, match="malformed"):
        c.decode(c._encoder.encode({"t": "no.such.tag", "sender": "a"}))
    with pytest.raises(WireError, match="malformed"):
        c.decode(c._encoder.encode({"t": "s1.ballot", "sender": "a", "choice": 3}))


async def next_message(ch):  # type: ignore[no-untyped-def]
    """The next protocol message of a channel, skipping membership changes."""
    while True:
        item = await ch.receive()
        if not isinstance(item, MembersChanged):
            return item


async def test_channel_messages_cross_sessions_and_early_ones_wait(router: tuple[str, ...]) -> None:
    """A message sent before the receiver opens the instance is kept and delivered on open."""
    cfg = BusConfig(connect=router)
    async with Bus("m", "a", cfg) as a, Bus("m", "b", cfg) as b:
        await a.membership.wait_for({"a", "b"}, 5)
        await b.membership.wait_for({"a", "b"}, 5)
        ch_a = a.open("team", "x~terminate~1")
        await ch_a.send(Done(sender="a"))
        await until(lambda: len(b._pending) == 1)
        ch_b = b.open("team", "x~terminate~1")
        got = await asyncio.wait_for(next_message(ch_b), 5)
        assert isinstance(got, Done) and got.sender == "a" and got.instance == "x~terminate~1"
        own = await asyncio.wait_for(next_message(ch_a), 5)  # the sender hears itself too
        assert isinstance(own, Done)
        assert a.counters.sent == 1 and a.counters.sent_bytes > 0


async def test_a_message_for_one_member_reaches_that_member_alone(router: tuple[str, ...]) -> None:
    """send_to puts a ballot in the caller's inbox: the caller receives it, the other voter never does."""
    cfg = BusConfig(connect=router)
    async with Bus("m", "a", cfg) as a, Bus("m", "b", cfg) as b, Bus("m", "c", cfg) as c:
        for bus in (a, b, c):
            await bus.membership.wait_for({"a", "b", "c"}, 5)
        ch = {bus.robot: bus.open("team", "v~decide~1") for bus in (a, b, c)}
        await ch["b"].send_to("a", Ballot(sender="b", choice="x"))
        await ch["b"].send(Done(sender="b"))  # to all, after the ballot
        got_a = [await asyncio.wait_for(next_message(ch["a"]), 5) for _ in range(2)]
        got_c = await asyncio.wait_for(next_message(ch["c"]), 5)
        assert {type(m) for m in got_a} == {Ballot, Done}
        assert isinstance(got_c, Done) and c.counters.received == 1  # c never decoded the ballot
        assert Keys("m").parse_team("bite/m/team/team/to/a/v~decide~1/s1.ballot/b") == TeamKey(
            "team", "v~decide~1", "s1.ballot", "b", "a"
        )


async def test_a_round_wakes_the_loop_once_and_a_lost_member_releases_it(router: tuple[str, ...]) -> None:
    """Expected ballots are held on zenoh's side until all are in; a member leaving hands over what came."""
    cfg = BusConfig(connect=router)
    async with Bus("m", "a", cfg) as a, Bus("m", "b", cfg) as b, Bus("m", "c", cfg) as c:
        for bus in (a, b, c):
            await bus.membership.wait_for({"a", "b", "c"}, 5)
        ch_a, ch_b, ch_c = a.open("team", "r~decide~1"), b.open("team", "r~decide~1"), c.open("team", "r~decide~1")
        ch_a.expect(Ballot, {"b", "c"})
        await ch_b.send_to("a", Ballot(sender="b", choice="x"))
        await ch_c.send_to("a", Ballot(sender="c", choice="y"))
        got = [await asyncio.wait_for(ch_a.receive(), 5) for _ in range(2)]
        assert {m.sender for m in got} == {"b", "c"} and a.rounds.saved == 1  # both came in one hand-off
        ch_a2, ch_b2 = a.open("team", "r~decide~2"), b.open("team", "r~decide~2")
        ch_a2.expect(Ballot, {"b", "c"})
        await ch_b2.send_to("a", Ballot(sender="b", choice="x"))
        await until(lambda: bool((r := a.rounds.get("r~decide~2")) and r.held))  # held at a
        await c.close()  # c leaves without voting: b's held ballot is released, then the news
        first = await asyncio.wait_for(ch_a2.receive(), 5)
        second = await asyncio.wait_for(ch_a2.receive(), 5)
        assert isinstance(first, Ballot) and first.sender == "b"
        assert isinstance(second, MembersChanged) and "c" not in second.alive


async def test_a_message_whose_handling_raises_costs_no_other_message() -> None:
    """A message whose handling raises is counted and skipped; the rest of its batch is delivered."""

    def broken_listener(subteam: str, msg: Inform) -> None:
        raise RuntimeError("a listener with a bug")

    bus = Bus("m", "b", BusConfig(), events=BusEvents(inform=broken_listener))
    ch = bus.open("team", "i")
    codec = Codec()
    inform = codec.encode(Inform(sender="a", facts={"x": 1}))
    ballot = codec.encode(Ballot(sender="a", instance="i", choice="y"))
    bus.on_team(
        [("bite/m/team/team/inform/a", inform, False, None), ("bite/m/team/team/i/s1.ballot/a", ballot, False, None)]
    )
    got = await asyncio.wait_for(ch.receive(), 5)
    assert isinstance(got, Ballot) and got.choice == "y" and bus.counters.errors == 1


async def test_bad_messages_are_counted_and_dropped(router: tuple[str, ...]) -> None:
    """Garbage, oversized and spoofed messages are dropped and counted; the bus keeps working."""
    async with Bus("m", "b", BusConfig(connect=router)) as b:
        ch = b.open("team", "i")
        raw = await asyncio.to_thread(raw_session, router)
        try:
            codec = Codec()
            put = partial(raw.put, congestion_control=zenoh.CongestionControl.BLOCK)
            put("bite/m/team/team/i/s1.ballot/a", b"\xc1\xc1not msgpack")
            put("bite/m/team/team/i/s1.ballot/a", b"\x00" * (70 * 1024))
            put("bite/m/team/team/i/s1.ballot/a", codec.encode(Ballot(sender="c", instance="i", choice="x")))
            put("bite/m/team/team/i/s1.ballot/a", codec.encode(Ballot(sender="a", instance="i", choice="y")))
            got = await asyncio.wait_for(next_message(ch), 5)
        finally:
            await asyncio.to_thread(raw.close)
        assert isinstance(got, Ballot) and got.choice == "y"
        assert b.counters.malformed == 2 and b.counters.spoofed == 1


async def test_informs_reach_the_world_model_callback(router: tuple[str, ...]) -> None:
    """Informs from a teammate are handed to the inform event; the sender does not hear its own."""
    cfg = BusConfig(connect=router)
    heard: dict[str, list[Inform]] = {"a": [], "b": []}
    hear = {r: BusEvents(inform=lambda team, m, r=r: heard[r].append(m)) for r in "ab"}
    async with Bus("m", "a", cfg, events=hear["a"]) as a, Bus("m", "b", cfg, events=hear["b"]) as b:
        await b.membership.wait_for({"a"}, 5)
        a.inform("team", Inform(sender="a", facts={"progress": 3000}, behavior="triangle", reason="until"))
        await until(lambda: len(heard["b"]) == 1)
        assert heard["b"][0].facts == {"progress": 3000} and heard["a"] == []


async def test_a_robot_cannot_join_twice(router: tuple[str, ...]) -> None:
    """A second agent for a robot id already running is refused: at start, or by its later claim."""
    from bite.errors import DuplicateRobotError

    cfg = BusConfig(connect=router)
    async with Bus("m", "a", cfg) as first:
        twin = Bus("m", "a", cfg)
        refused = ""
        try:
            await twin.start()  # the one-shot check usually refuses here...
        except DuplicateRobotError as exc:
            refused = str(exc)
        if refused:
            assert "'a' is already running in mission 'm'" in refused
        else:  # ...and when it misses the token (a loaded machine), the claim watch must not
            try:
                async with asyncio.timeout(10):
                    while twin.duplicate_of is None:  # noqa: ASYNC110 -- set from zenoh's thread
                        await asyncio.sleep(0.01)
            finally:
                await twin.close()
        assert first.duplicate_of is None  # the earlier agent is never the one refused


async def test_an_agent_may_start_before_its_router() -> None:
    """Bus.start retries a router that is not up yet, and names the endpoint when it gives up."""
    from bite.bus import Router, free_port
    from bite.errors import PeerLostError

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with pytest.raises(PeerLostError, match=endpoint):
        await Bus("m", "a", BusConfig(connect=(endpoint,))).start(connect_within=0.5)
    bus = Bus("m", "a", BusConfig(connect=(endpoint,)))
    with structlog.testing.capture_logs() as logs:
        starting = asyncio.get_running_loop().create_task(bus.start(connect_within=20))
        await until(lambda: any(e["event"] == "router_unreachable_retrying" for e in logs))  # retrying...
    async with Router((endpoint,)):  # ...when the router comes up
        await asyncio.wait_for(starting, 20)
        assert await bus.membership.wait_for({"a"}, 5) == frozenset()
        await bus.close()


async def test_channel_keeps_order_bound_and_wakes_its_receiver() -> None:
    """A channel hands items over in delivery order, wakes a waiting receiver, and counts overflow."""
    bus = Bus("m", "a", BusConfig(), channel_capacity=3)  # never started: the channel alone
    ch = bus.open("team", "x~decide~1")
    waiting = asyncio.ensure_future(ch.receive())
    await asyncio.sleep(0)  # the receiver is now waiting on an empty channel
    assert not waiting.done()
    first = Ballot(sender="b", instance="x~decide~1", choice="x")
    ch.deliver(first)
    assert await asyncio.wait_for(waiting, 5) == first
    batch = [Ballot(sender=s, instance="x~decide~1", choice="y") for s in ("b", "c")]
    for item in [*batch, MembersChanged(frozenset({"a", "b"}))]:
        ch.deliver(item)
    ch.deliver(Done(sender="c", instance="x~decide~1"))  # beyond the capacity of 3: dropped, counted
    assert bus.counters.overflow == 1 and len(ch.queued()) == 3
    got = [await asyncio.wait_for(ch.receive(), 5) for _ in range(3)]
    assert got == [*batch, MembersChanged(frozenset({"a", "b"}))]
    assert {("s1.ballot", "b"), ("s1.ballot", "c")} <= ch.seen
    late = asyncio.ensure_future(ch.receive())
    await asyncio.sleep(0)
    late.cancel()  # a receiver given up on (an interaction's timeout) leaves the channel usable
    with pytest.raises(asyncio.CancelledError):
        await late
    ch.deliver(first)
    assert await asyncio.wait_for(ch.receive(), 5) == first


async def test_decision_records_skip_zenoh_while_unheard_and_reach_a_monitor_that_comes(
    router: tuple[str, ...],
) -> None:
    """No subscriber: once the publisher settled, a record is not put; a monitor that subscribes
    later is reported by zenoh's matching listener, and gets the next record."""

    def record(n: int) -> DecisionRecord:
        return DecisionRecord(
            sender="a", instance=f"p~decide~{n}", point="p", kind="decide", protocol="SF8", subteam="t"
        )

    async with Bus("m", "a", BusConfig(connect=router)) as a:
        a.publish_decision(record(1))  # before it settles: put, as zenoh would
        assert isinstance(a.carrier, OwnSession)
        [heard] = a.carrier.publishers.heard()
        assert heard.now()
        heard.settle_at = 0.0  # as if its first second had passed
        a.publish_decision(record(2))
        assert heard.heard is False  # read once, after it settled: no one subscribes
        got: list[str] = []
        codec = Codec()
        monitor = await asyncio.to_thread(raw_session, router)
        sub = monitor.declare_subscriber(
            a.keys.decision_all(), lambda s: got.append(codec.decode(s.payload.to_bytes()).instance)
        )
        try:
            await until(lambda: heard.heard is True, 5)
            a.publish_decision(record(3))
            await until(lambda: bool(got), 5)
            assert got == ["p~decide~3"]
        finally:
            sub.undeclare()
            await asyncio.to_thread(monitor.close)


def test_a_matching_change_during_the_first_read_is_not_overwritten() -> None:
    """Zenoh reports a subscriber while the bus reads the status once: the report wins."""
    import threading

    class _Status:
        matching = False

    class _Pub:
        def __init__(self) -> None:
            self.heard: Any = None
            self.reporter: threading.Thread | None = None

        def declare_matching_listener(self, cb: Any) -> object:
            return object()

        @property
        def matching_status(self) -> _Status:  # zenoh's thread reports True while this read is under way
            assert self.heard is not None
            self.reporter = threading.Thread(target=self.heard._changed, args=(type("S", (), {"matching": True}),))
            self.reporter.start()
            self.reporter.join(0.2)  # it cannot land while the read holds the lock
            return _Status()

    pub = _Pub()
    heard = Heard(pub)  # type: ignore[arg-type]
    pub.heard = heard
    heard.settle_at = 0.0
    assert heard.now() is False  # what the read said
    assert pub.reporter is not None
    pub.reporter.join(5)
    assert heard.now() is True  # the report that came meanwhile stands
