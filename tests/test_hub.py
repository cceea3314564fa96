"""The process hub: buses of one process share one zenoh session and talk to each other in Python."""

from __future__ import annotations

import asyncio

import pytest
import zenoh
from structlog.testing import capture_logs

from bite.bus import Bus, BusConfig, BusEvents, Codec, Keys, RobotState
from bite.bus.hub import hubs, shares
from bite.bus.session import live_sessions
from bite.bus.shared import MEMO, SharedCodec, SharedKeys
from bite.errors import DuplicateRobotError, WireError
from bite.interactions import BUILTIN
from bite.interactions.s1 import Ballot
from bite.interactions.s3 import Done
from bite.interactions.sf8 import Vote
from bite.kernel import MembersChanged
from bite.spec import load_team
from bite.team.runner import run_team, team_config

from aibo_helpers import until
from conftest import FORMATION, raw_session
from kernel_helpers import Results, point_control


async def next_message(ch):  # type: ignore[no-untyped-def]
    """The next protocol message of a channel, skipping membership changes."""
    while True:
        item = await asyncio.wait_for(ch.receive(), 5)
        if not isinstance(item, MembersChanged):
            return item


def messages(ch):  # type: ignore[no-untyped-def]
    """The protocol messages delivered to ``ch`` and not received yet."""
    return [m for m in ch.queued() if not isinstance(m, MembersChanged)]


async def started(*buses: Bus) -> None:
    """Start ``buses`` and wait until each sees all of them alive."""
    await asyncio.gather(*(b.start() for b in buses))
    names = {b.robot for b in buses}
    for b in buses:
        assert await b.membership.wait_for(names, 10) == frozenset()


def test_a_per_robot_certificate_is_never_shared() -> None:
    """share_session is honoured for plain and CA-only configs, refused with a client certificate."""
    assert not shares(BusConfig())
    assert shares(BusConfig(share_session=True))
    assert shares(BusConfig(share_session=True, extra=BusConfig.tls("ca.pem")))
    assert not shares(BusConfig(share_session=True, extra=BusConfig.tls("ca.pem", "a.pem", "a.key")))


def test_shared_parsing_and_decoding_answer_as_a_bus_own_would() -> None:
    """The shared key parser and codec return what Keys and Codec do, remember it (bounded), and never a failure."""
    keys, own = SharedKeys("m"), Keys("m")
    key = own.inbox("team", "b", "x~decide~1", "s1.ballot", "a")
    assert keys.parse_team(key) == own.parse_team(key) and keys.parse_team(key) is keys.parse_team(key)
    codec = SharedCodec()
    data = Codec().encode(Ballot(sender="a", instance="i", choice="x"))
    assert codec.decode(data) == Ballot(sender="a", instance="i", choice="x")
    assert codec.decode(data) is codec.decode(data)
    for _ in range(2):  # a malformed payload fails for every member that gets it
        with pytest.raises(WireError, match="malformed"):
            codec.decode(b"\xc1garbage")
    for i in range(MEMO + 10):
        codec.decode(Codec().encode(Done(sender="a", instance=f"i{i}")))
        keys.parse_team(own.step("team", f"i{i}", "s3.done", "a"))
    assert len(codec._decoded) == MEMO and len(keys._parsed) == MEMO


async def test_a_bad_message_from_outside_is_counted_by_each_sharing_bus(router: tuple[str, ...]) -> None:
    """A malformed payload and a spoofed sender put by a stranger are dropped and counted by each member, as before."""
    shared = BusConfig(connect=router, share_session=True)
    a, b = Bus("m", "a", shared), Bus("m", "b", shared)
    await started(a, b)
    stranger = await asyncio.to_thread(raw_session, router)
    try:
        ch = {bus.robot: bus.open("team", "x~terminate~1") for bus in (a, b)}
        key = a.keys.step("team", "x~terminate~1", "s3.done", "z")
        for data in (
            b"\xc1garbage",
            Codec().encode(Done(sender="y", instance=ch["a"].instance)),
            Codec().encode(Done(sender="z", instance=ch["a"].instance)),
        ):
            stranger.put(key, data, congestion_control=zenoh.CongestionControl.BLOCK)
        for r in "ab":  # the good one, behind the two bad ones from the same session
            assert (await next_message(ch[r])).sender == "z"
        assert (a.counters.malformed, a.counters.spoofed) == (b.counters.malformed, b.counters.spoofed) == (1, 1)
    finally:
        await asyncio.to_thread(stranger.close)
        await asyncio.gather(a.close(), b.close())


async def test_sharing_buses_hear_each_other_once_and_a_separate_session_hears_both(router: tuple[str, ...]) -> None:
    """Two buses on one session get each other's message once; a bus of its own session hears and is heard by both."""
    shared = BusConfig(connect=router, share_session=True)
    before = live_sessions()
    a, b, c = Bus("m", "a", shared), Bus("m", "b", shared), Bus("m", "c", BusConfig(connect=router))
    await started(a, b, c)
    try:
        assert live_sessions() - before == 2 and hubs() == 1 and a.session is b.session
        ch = {bus.robot: bus.open("team", "x~terminate~1") for bus in (a, b, c)}
        await ch["a"].send(Done(sender="a"))
        for r in "abc":
            got = await next_message(ch[r])
            assert (got.sender, got.instance) == ("a", "x~terminate~1")
        await ch["c"].send(Done(sender="c"))  # through the router: behind any stray copy of a's
        for r in "abc":
            got = await next_message(ch[r])
            assert got.sender == "c"
        await ch["b"].send(Done(sender="b"))
        for r in "abc":
            assert (await next_message(ch[r])).sender == "b"
        assert all(messages(ch[r]) == [] for r in "abc")  # nothing delivered twice
        # decoded: the two others' messages (a robot's own copy never goes round)
        assert a.counters.received == b.counters.received == c.counters.received == 2
    finally:
        await asyncio.gather(a.close(), b.close(), c.close())
    assert live_sessions() == before and hubs() == 0


async def test_an_inbox_message_reaches_its_recipient_only(router: tuple[str, ...]) -> None:
    """A ballot to one sharing member reaches it alone, from a sharing sender and from another session."""
    shared = BusConfig(connect=router, share_session=True)
    a, b, c = (Bus("m", r, shared) for r in "abc")
    d = Bus("m", "d", BusConfig(connect=router))
    await started(a, b, c, d)
    try:
        ch = {bus.robot: bus.open("team", "x~decide~1") for bus in (a, b, c, d)}
        await ch["a"].send_to("b", Ballot(sender="a", choice="x"))
        assert (await next_message(ch["b"])).sender == "a"
        await ch["d"].send_to("c", Ballot(sender="d", choice="y"))
        assert (await next_message(ch["c"])).sender == "d"
        await ch["d"].send(Done(sender="d"))  # a barrier every member hears, through the router
        for r in "abcd":  # d's own copy too
            assert isinstance(await next_message(ch[r]), Done)
        assert all(messages(ch[r]) == [] for r in "abcd")
        assert (a.counters.received, b.counters.received, c.counters.received) == (1, 2, 2)
        assert d.counters.received == 0
    finally:
        await asyncio.gather(a.close(), b.close(), c.close(), d.close())


async def test_a_robot_hears_its_own_message_once(router: tuple[str, ...]) -> None:
    """A sharing member's own message comes back to it once, from its loopback, never from the hub."""
    shared = BusConfig(connect=router, share_session=True)
    a, b = Bus("m", "a", shared), Bus("m", "b", shared)
    await started(a, b)
    try:
        ch_a, ch_b = a.open("team", "x~terminate~1"), b.open("team", "x~terminate~1")
        await ch_a.send(Done(sender="a"))
        assert (await next_message(ch_a)).sender == "a"
        assert (await next_message(ch_b)).sender == "a"
        await ch_b.send(Done(sender="b"))  # handed over after a's, in order: a barrier
        assert (await next_message(ch_a)).sender == "b"
        assert messages(ch_a) == [] and a.counters.received == 1
    finally:
        await asyncio.gather(a.close(), b.close())


async def test_the_last_bus_out_closes_the_shared_session(router: tuple[str, ...]) -> None:
    """Closing one sharing bus leaves the other working (and the team sees it go); the last close closes the session."""
    shared = BusConfig(connect=router, share_session=True)
    before = live_sessions()
    a, b, c = Bus("m", "a", shared), Bus("m", "b", shared), Bus("m", "c", BusConfig(connect=router))
    await started(a, b, c)
    gone = {bus.robot: asyncio.Event() for bus in (b, c)}
    for bus in (b, c):
        bus.membership.subscribe(lambda robot, joined, r=bus.robot: robot == "a" and not joined and gone[r].set())
    try:
        await a.close()
        assert live_sessions() - before == 2 and hubs() == 1
        async with asyncio.timeout(5):  # a's token went with it, for its session mate and for the other session
            await asyncio.gather(*(e.wait() for e in gone.values()))
        ch_b, ch_c = b.open("team", "y~terminate~1"), c.open("team", "y~terminate~1")
        await ch_b.send(Done(sender="b"))
        assert (await next_message(ch_c)).sender == "b"
        await ch_c.send(Done(sender="c"))
        assert (await next_message(ch_b)).sender == "b"
        assert (await next_message(ch_b)).sender == "c"
        await b.close()
        assert live_sessions() - before == 1 and hubs() == 0
    finally:
        await asyncio.gather(a.close(), b.close(), c.close())
    assert live_sessions() == before


async def test_a_second_bus_for_a_robot_in_the_process_is_refused(router: tuple[str, ...]) -> None:
    """A second sharing bus for a robot already in the hub raises DuplicateRobotError; the first goes on."""
    shared = BusConfig(connect=router, share_session=True)
    before = live_sessions()
    a, b = Bus("m", "a", shared), Bus("m", "b", shared)
    await started(a, b)
    try:
        with pytest.raises(DuplicateRobotError, match="already running"):
            await Bus("m", "a", shared).start()
        assert live_sessions() - before == 1
        ch_a, ch_b = a.open("team", "z~terminate~1"), b.open("team", "z~terminate~1")
        await ch_b.send(Done(sender="b"))
        assert (await next_message(ch_a)).sender == "b"
    finally:
        await asyncio.gather(a.close(), b.close())
    assert live_sessions() == before


async def test_states_reach_every_monitor_once_through_the_hub(router: tuple[str, ...]) -> None:
    """A sharing bus's state reaches its session mates and another session, not itself; the other's reaches both."""
    shared = BusConfig(connect=router, share_session=True)
    heard: dict[str, asyncio.Queue[tuple[str, int]]] = {r: asyncio.Queue() for r in "abc"}
    events = {r: BusEvents(state=lambda st, q=heard[r]: q.put_nowait((st.sender, st.seq))) for r in "abc"}
    a, b = Bus("m", "a", shared, events=events["a"]), Bus("m", "b", shared, events=events["b"])
    c = Bus("m", "c", BusConfig(connect=router), events=events["c"])
    await asyncio.gather(*(bus.start(monitor_states=True) for bus in (a, b, c)))
    try:
        for bus in (a, b, c):
            assert await bus.membership.wait_for({"a", "b", "c"}, 10) == frozenset()
        a.publish_state(RobotState(sender="a", status="running", seq=1), final=True)
        for r in "bc":
            assert await asyncio.wait_for(heard[r].get(), 5) == ("a", 1)
        c.publish_state(RobotState(sender="c", status="running", seq=2), final=True)
        for r in "ab":
            assert await asyncio.wait_for(heard[r].get(), 5) == ("c", 2)
        assert all(heard[r].empty() for r in "abc")  # once each, behind the router's round trip
    finally:
        await asyncio.gather(a.close(), b.close(), c.close())


async def _agree(router: tuple[str, ...], protocol: str, robots: list[str], sharing: int, runs: int) -> None:
    """The first ``sharing`` of ``robots`` on one session, the rest on their own: every run of a
    point bound to ``protocol`` commits one result at every member, without a fallback."""
    buses = [Bus("vote", r, BusConfig(connect=router, share_session=i < sharing)) for i, r in enumerate(robots)]
    await started(*buses)
    obs = Results()
    try:
        controls = [point_control(protocol, robots, r, b, obs) for r, b in zip(robots, buses, strict=True)]
        for _ in range(runs):  # the point anew each run, under a new instance
            obs.results.clear()
            async with asyncio.timeout(20):
                await asyncio.gather(*(c.run() for c in controls))
            assert {r: o for r, (_, o) in obs.results.items()} == dict.fromkeys(robots, "ok")
            assert len({str(res) for res, _ in obs.results.values()}) == 1
    finally:
        await asyncio.gather(*(b.close() for b in buses))


async def test_sf8_among_three_sharing_buses_and_a_separate_one_agrees(router: tuple[str, ...]) -> None:
    """An all-to-all SF8 vote among three buses on one session and one on its own commits one result."""
    await _agree(router, "SF8", ["a", "b", "c", "d"], sharing=3, runs=3)


async def test_the_in_process_team_of_run_team_shares_one_session() -> None:
    """bite run's in-process agents open one hub for the whole team, finish the mission, and close it."""
    team = load_team(FORMATION)
    with capture_logs() as logs:
        async with asyncio.timeout(60):
            report = await run_team(team, team_config(team, driver={"kind": "kinematic"}, speed=20))
    assert report.ok, [r.error for r in report.reports]
    opened = [e for e in logs if e["event"] == "hub_opened"]
    assert len(opened) == 1 and opened[0]["mission"] == team.spec.mission and hubs() == 0
    assert all(r.config is not None and r.config.bus.share_session for r in report.reports)


async def test_team_traffic_stays_home_until_someone_elsewhere_subscribes(router: tuple[str, ...]) -> None:
    """All teammates in the hub, no other session listening: a put skips zenoh; one elsewhere gets the next."""
    shared = BusConfig(connect=router, share_session=True)
    a, b = Bus("m", "a", shared), Bus("m", "b", shared)
    await started(a, b)
    hub = a.carrier
    assert hub is not None
    try:
        await until(lambda: not hub._afar, 5)  # zenoh reports no subscriber elsewhere; the hub waits 0.2 s
        await a.open("team", "home~1").send(Done(sender="a", instance="home~1"))
        got = await next_message(b.open("team", "home~1"))
        assert got == Done(sender="a", instance="home~1") and hub.kept_home == 1

        heard: list[str] = []
        outsider = await asyncio.to_thread(raw_session, router)
        sub = outsider.declare_subscriber("bite/m/team/**", lambda s: heard.append(str(s.key_expr)))
        try:
            await until(lambda: hub._afar, 5)  # zenoh told the hub's probe that a subscriber elsewhere appeared
            await a.open("team", "home~2").send(Done(sender="a", instance="home~2"))
            assert await next_message(b.open("team", "home~2")) == Done(sender="a", instance="home~2")
            await until(lambda: bool(heard), 5)
            assert heard == ["bite/m/team/team/home~2/s3.done/a"] and hub.kept_home == 1
        finally:
            sub.undeclare()
            await asyncio.to_thread(outsider.close)
    finally:
        await asyncio.gather(a.close(), b.close())


async def test_a_round_put_in_one_turn_reaches_every_member_whole_and_once(router: tuple[str, ...]) -> None:
    """Every member's vote, put in one turn of the loop, is handed to each of the others as one
    run: each channel holds every vote once (its own from its loopback), in send order, counted."""
    shared = BusConfig(connect=router, share_session=True)
    buses = [Bus("m", r, shared) for r in "abcd"]
    await started(*buses)
    hub = buses[0].carrier
    assert hub is not None
    try:
        ch = {b.robot: b.open("team", "v~decide~1") for b in buses}
        local = hub.local
        for r in "abcd":  # no wait in between: the hub hands them over together, after this turn
            await ch[r].send(Vote(sender=r, choice="x", candidates=["x", "y"]))
        assert [m.sender for m in messages(ch["c"])] == ["c"]  # its own copy only, so far
        await until(lambda: len(messages(ch["a"])) == 4, 5)
        for r in "abcd":
            assert sorted(m.sender for m in messages(ch[r])) == list("abcd")
            others = [m.sender for m in messages(ch[r]) if m.sender != r]
            assert others == [s for s in "abcd" if s != r]  # in send order
            b = buses["abcd".index(r)]
            assert b.counters.received == 3 and b.counters.received_by_tag == {"sf8.vote": 3}
        assert hub.local - local == 12
    finally:
        await asyncio.gather(*(b.close() for b in buses))


async def test_a_run_waits_in_pending_for_a_channel_not_open_yet(router: tuple[str, ...]) -> None:
    """Votes handed to a member that has not opened the instance yet are delivered when it does."""
    shared = BusConfig(connect=router, share_session=True)
    a, b, c = (Bus("m", r, shared) for r in "abc")
    await started(a, b, c)
    try:
        ch_a, ch_b = a.open("team", "v~decide~2"), b.open("team", "v~decide~2")
        await ch_a.send(Vote(sender="a", choice="x", candidates=["x"]))
        await ch_b.send(Vote(sender="b", choice="y", candidates=["y"]))
        await until(lambda: len(messages(ch_a)) == 2, 5)
        # c's share was handed over in the same call, into its pending store
        assert [m.sender for m in messages(c.open("team", "v~decide~2"))] == ["a", "b"]
        assert c.counters.received == 2
    finally:
        await asyncio.gather(a.close(), b.close(), c.close())


async def test_copies_sent_again_through_the_hub_are_dropped_as_duplicates(router: tuple[str, ...]) -> None:
    """A member that puts its votes again (after an outage) has them counted as duplicates by the
    others, not delivered twice: a run with a copy sent again goes one message at a time."""
    shared = BusConfig(connect=router, share_session=True)
    a, b = Bus("m", "a", shared), Bus("m", "b", shared)
    await started(a, b)
    try:
        ch_a, ch_b = a.open("team", "v~decide~3"), b.open("team", "v~decide~3")
        await ch_a.send(Vote(sender="a", choice="x", candidates=["x"]))
        await until(lambda: len(messages(ch_b)) == 1, 5)
        assert a.resend(0.0) == 1
        await until(lambda: b.counters.duplicates == 1, 5)
        assert [m.sender for m in messages(ch_b)] == ["a"] and b.counters.received == 2
    finally:
        await asyncio.gather(a.close(), b.close())


async def test_a_member_with_a_codec_of_its_own_is_never_decoded_for_by_another(router: tuple[str, ...]) -> None:
    """A vote from a member whose codec allows big messages does not join a run decoded with the
    others' codec: a member with the usual cap still refuses it, as with a session of its own."""
    shared = BusConfig(connect=router, share_session=True)
    a, c = Bus("m", "a", shared), Bus("m", "c", shared)
    b = Bus("m", "b", shared, codec=Codec(4 * 65536))
    await started(a, b, c)
    try:
        ch = {bus.robot: bus.open("team", "v~decide~4") for bus in (a, b, c)}
        await ch["a"].send(Vote(sender="a", choice="x", candidates=["x"]))
        await ch["b"].send(Vote(sender="b", choice="x", candidates=["x" * 75_000]))  # 75 kB: over c's cap
        await until(lambda: c.counters.malformed == 1, 5)
        assert [m.sender for m in messages(ch["c"])] == ["a"]
        assert sorted(m.sender for m in messages(ch["a"])) == ["a"]  # a refuses it too
    finally:
        await asyncio.gather(a.close(), b.close(), c.close())


async def test_a_round_left_open_for_a_teammate_elsewhere_is_released_by_a_step_at_home(
    router: tuple[str, ...],
) -> None:
    """A step that waits for a robot of another process opens a round; the next step, whose
    senders are all in the hub, releases it instead of leaving it to hold what comes."""
    shared = BusConfig(connect=router, share_session=True)
    a, b = Bus("m", "a", shared), Bus("m", "b", shared)
    c = Bus("m", "c", BusConfig(connect=router))
    await started(a, b, c)
    try:
        ch = a.open("team", "v~decide~5")
        ch.expect(Vote, {"b", "c"})  # c is elsewhere: a round, collected on zenoh's side
        assert a.rounds.open
        ch.expect(Done, {"a", "b"})  # all at home: no round, and the old one goes
        assert not a.rounds.open
    finally:
        await asyncio.gather(a.close(), b.close(), c.close())


@pytest.mark.parametrize("protocol", sorted(BUILTIN))
async def test_every_protocol_agrees_among_sharing_buses_and_buses_of_their_own(
    router: tuple[str, ...], protocol: str
) -> None:
    """Three members in the hub and two with sessions of their own: every built-in protocol
    commits one result at every member, twice, without a fallback (runs, rounds and the
    message-by-message path all in play)."""
    await _agree(router, protocol, ["a", "b", "c", "d", "e"], sharing=3, runs=2)
