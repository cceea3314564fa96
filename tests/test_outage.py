"""Nothing sent during a router outage is lost: real router process, killed and restarted."""

from __future__ import annotations

import asyncio
from pathlib import Path

from bite.bus import Bus, BusConfig, BusEvents, Inform
from bite.bus.pending import Pending
from bite.bus.resend import InformOrder, SentLog
from bite.bus.session import free_port
from bite.chaos.procs import RouterProcess
from bite.interactions.s3 import Done
from bite.kernel import MembersChanged

from aibo_helpers import until
from conftest import raw_session


async def _messages(ch, n: int, within: float = 20.0) -> list[object]:  # type: ignore[no-untyped-def]
    """The next ``n`` protocol messages of a channel (membership changes skipped)."""
    out: list[object] = []
    async with asyncio.timeout(within):
        while len(out) < n:
            item = await ch.receive()
            if not isinstance(item, MembersChanged):
                out.append(item)
    return out


async def test_a_done_sent_while_the_router_is_down_arrives_once_after_it_returns(tmp_path: Path) -> None:
    """b's ``done`` put during the outage reaches a after the restart; the one a had is not doubled;
    membership is held through the outage, and only c, which left meanwhile, is dropped after it."""
    router = RouterProcess(free_port(), tmp_path / "router.log")
    await router.start()
    cfg = BusConfig(connect=(router.endpoint,), lease_ms=1000)
    cuts: list[bool] = []
    heard: list[dict[str, object]] = []
    events = BusEvents(cut_off=cuts.append, inform=lambda subteam, msg: heard.append(dict(msg.facts)))
    a, b, c = Bus("outage", "a", cfg, events=events), Bus("outage", "b", cfg), Bus("outage", "c", cfg)
    try:
        for bus in (a, b, c):
            await bus.start()
        await until(lambda: {"a", "b", "c"} <= a.alive() and {"a", "b"} <= b.alive(), within=10)
        ch_a, ch_b = a.open("team", "go~terminate~1"), b.open("team", "go~terminate~1")
        await ch_b.send(Done(sender="b", instance="go~terminate~1"))
        (first,) = await _messages(ch_a, 1)
        assert isinstance(first, Done) and first.sender == "b"

        await router.kill()
        await until(lambda: a.cut_off and b.cut_off, within=10)
        assert {"a", "b", "c"} <= a.alive()  # held as it was: the router is lost, not the teammates
        await c.close()
        b.inform("team", Inform(sender="b", facts={"at_goal": True}))
        ch_b2, ch_a2 = b.open("team", "go~terminate~2"), a.open("team", "go~terminate~2")
        await ch_b2.send(Done(sender="b", instance="go~terminate~2"))  # nobody hears it now
        await router.start()

        (again,) = await _messages(ch_a2, 1)
        assert isinstance(again, Done) and again.instance == "go~terminate~2"
        await until(lambda: heard == [{"at_goal": True}], within=10)
        assert b.counters.resent >= 3  # the done of instance 1, the inform, the done of instance 2
        await until(lambda: a.counters.duplicates >= 1, within=10)  # instance 1's done came again: dropped
        assert all(isinstance(x, MembersChanged) for x in ch_a.queued())
        assert ch_a2.seen == {("s3.done", "b")}
        await until(lambda: not a.cut_off and "c" not in a.alive(), within=10)
        assert cuts == [True, False] and {"a", "b"} <= a.alive()
    finally:
        for bus in (a, b, c):
            await bus.close()
        await router.kill()


def test_a_copy_of_an_older_inform_never_overrides_a_newer_value() -> None:
    """Facts of an inform sent again are taken only where no newer one from that sender was."""
    order = InformOrder()
    assert order.fresh("b", 2, {"x": 2}) == {"x": 2}
    assert order.fresh("b", 1, {"x": 1, "y": 1}, resent=True) == {"y": 1}  # x: 2 is newer
    assert order.fresh("b", 2, {"x": 2}, resent=True) == {}  # already taken
    assert order.fresh("b", 1, {"x": 1}) == {"x": 1}  # an original is always taken
    assert order.stale == 2


def test_the_sent_log_forgets_by_age_and_size() -> None:
    """Only what was put within ``keep_s``, at most ``limit`` entries, is kept to send again."""
    now = [0.0]
    log = SentLog(keep_s=10.0, limit=3, clock=lambda: now[0])
    for i in range(4):
        now[0] = float(i)
        log.add(f"k{i}", b"x")
    assert [s.key for s in log.since(0.0)] == ["k1", "k2", "k3"]
    now[0] = 12.5
    assert [s.key for s in log.since(0.0)] == ["k3"]
    assert [s.key for s in log.since(3.5)] == []


def test_the_sent_log_answers_for_a_group_from_what_was_put_under_it_lately() -> None:
    """A question about a group nothing was put under since ``t`` reads nothing (``skipped``); one
    about a group put under gets what was put since ``t``, oldest first, whatever its group."""
    now = [0.0]
    log = SentLog(keep_s=60.0, clock=lambda: now[0], group_of=lambda key: key.split("/", 1)[0])
    for i in range(6):
        now[0] = float(i)
        log.add(f"{'a' if i < 4 else 'b'}/k{i}", b"x")
    assert log.since(4.5, group="a") == [] and log.skipped == 1  # a's last put was at 3
    assert [s.key for s in log.since(2.5, group="a")] == ["a/k3", "b/k4", "b/k5"]  # the caller tells keys apart
    assert log.since(0.0, group="c") == [] and log.skipped == 2
    assert [s.key for s in log.since(4.5)] == ["b/k5"]  # without a group, as before


def test_a_flood_evicts_only_the_flooders_pending_messages() -> None:
    """Per-sender bounds: 5,000 early messages under a member's name, or under 900 made-up names,
    leave a quiet teammate's pending messages in place."""
    pending = Pending(limit=1000, per_sender=100, known=lambda s: s in {"b", "c"})
    legit = [Done(sender="c", instance=f"real~{i}") for i in range(3)]
    for m in legit:
        pending.add(m)
    for i in range(5000):
        pending.add(Done(sender="b", instance=f"junk~{i}"))
    assert len(pending) == 103 and pending.evicted == 4900
    assert [pending.take(f"real~{i}") for i in range(3)] == [[m] for m in legit]
    pending.add(Done(sender="c", instance="real~9"))
    for i in range(900):  # strangers share one allowance
        pending.add(Done(sender=f"x{i}", instance=f"junk2~{i}"))
    assert len(pending) == 201 and pending.take("real~9") == [Done(sender="c", instance="real~9")]
    everyone = Pending(limit=50, per_sender=40)  # the total bound: the biggest sender gives way
    everyone.add(Done(sender="c", instance="real~1"))
    for i in range(200):
        everyone.add(Done(sender=f"b{i % 2}", instance=f"junk3~{i}"))
    assert len(everyone) == 50 and everyone.take("real~1") == [Done(sender="c", instance="real~1")]


async def test_a_flood_through_a_real_router_leaves_a_teammates_early_message(router: tuple[str, ...]) -> None:
    """5,000 early messages from a stranger's session evict only its own: b's pending done survives."""
    import zenoh

    from bite.bus import Codec

    cfg = BusConfig(connect=router)
    async with Bus("m", "a", cfg) as a, Bus("m", "b", cfg) as b:
        await a.membership.wait_for({"a", "b"}, 5)
        await b.open("team", "real~1").send(Done(sender="b", instance="real~1"))  # a is not there yet
        await until(lambda: len(a._pending) == 1)
        raw = await asyncio.to_thread(raw_session, router)
        codec = Codec()

        def flood() -> None:  # from another thread, as a flooder is another process: a's loop keeps reading
            for i in range(5000):
                msg = codec.encode(Done(sender="mallory", instance=f"junk~{i}"))
                raw.put(
                    f"bite/m/team/team/junk~{i}/s3.done/mallory", msg, congestion_control=zenoh.CongestionControl.BLOCK
                )

        try:
            await asyncio.to_thread(flood)
            # each one decoded, or dropped before the loop because 4,096 were already waiting for it
            await until(lambda: a.counters.received + a.counters.overflow >= 5001, within=30)
        finally:
            await asyncio.to_thread(raw.close)
        assert a.counters.evicted + a.counters.overflow >= 5000 - 512 and len(a._pending) <= 513
        (got,) = await _messages(a.open("team", "real~1"), 1)
        assert isinstance(got, Done) and got.sender == "b"


async def test_an_inform_under_a_robots_own_key_is_known_forged_there(router: tuple[str, ...]) -> None:
    """A robot never hears its own informs back, so one under its key is a forgery: counted, not taken."""
    import zenoh

    from bite.bus import Codec

    cfg = BusConfig(connect=router)
    heard_a: list[object] = []
    heard_b: list[object] = []
    a_events = BusEvents(inform=lambda subteam, msg: heard_a.append(msg.facts))
    b_events = BusEvents(inform=lambda subteam, msg: heard_b.append(msg.facts))
    async with Bus("m", "a", cfg, events=a_events) as a, Bus("m", "b", cfg, events=b_events):
        await a.membership.wait_for({"a", "b"}, 5)
        a.inform("team", Inform(sender="a", facts={"x": 1}))
        await until(lambda: heard_b == [{"x": 1}])
        raw = await asyncio.to_thread(raw_session, router)
        try:
            forged = Codec().encode(Inform(sender="a", facts={"x": 99}))
            raw.put("bite/m/team/team/inform/a", forged, congestion_control=zenoh.CongestionControl.BLOCK)
            await until(lambda: a.counters.spoofed == 1 and len(heard_b) == 2)
        finally:
            await asyncio.to_thread(raw.close)
        assert heard_a == []  # a's own inform never came back to it, the forged one was refused
