"""Liveliness: membership follows the tokens, a vanished one settles first, dropped events are asked anew."""

from __future__ import annotations

from bite.bus import Bus, BusConfig, BusEvents, Inform

from aibo_helpers import until


async def test_membership_follows_liveliness(router: tuple[str, ...]) -> None:
    """A robot appears when its bus starts and disappears when it closes."""
    cfg = BusConfig(connect=router)
    async with Bus("m", "a", cfg) as a:
        events: list[tuple[str, bool]] = []
        a.membership.subscribe(lambda r, j: events.append((r, j)))
        b = Bus("m", "b", cfg)
        await b.start()
        assert await a.membership.wait_for({"b"}, 5) == frozenset()
        await b.close()
        await until(lambda: "b" not in a.alive())
        assert [e for e in events if e[0] == "b"] == [("b", True), ("b", False)]


async def test_a_token_back_within_the_settle_time_never_counts_as_lost(router: tuple[str, ...]) -> None:
    """A token that vanishes and is back before it settles: still a member, and it gets again what
    was sent meanwhile, which its bus hears once."""
    cfg = BusConfig(connect=router)
    heard: list[Inform] = []
    vanished: list[str] = []
    a_events, b_events = BusEvents(vanish=vanished.append), BusEvents(inform=lambda team, m: heard.append(m))
    async with Bus("m", "a", cfg, events=a_events) as a, Bus("m", "b", cfg, events=b_events) as b:
        assert await a.membership.wait_for({"b"}, 5) == frozenset()
        assert await b.membership.wait_for({"a"}, 5) == frozenset()
        changes: list[tuple[str, bool]] = []
        a.membership.subscribe(lambda r, j: changes.append((r, j)))
        key = a.keys.alive("b")
        a.liveliness.on_alive([(key, b"", True, None)])  # as zenoh reports a vanished token
        a.inform("team", Inform(sender="a", facts={"progress": 1}, behavior="x", reason="until"))
        a.liveliness.on_alive([(key, b"", False, None)])  # and its return, within SETTLE
        await until(lambda: a.liveliness._settle is None, within=5)  # the vanishing settled: nothing left
        assert "b" in a.alive() and changes == [] and vanished == ["b"]
        assert a.counters.resent >= 1
        await until(lambda: b.counters.received >= 2, within=5)  # the inform and the copy sent again
        assert [m.facts for m in heard] == [{"progress": 1}]


async def test_dropped_liveliness_events_make_the_bus_ask_who_is_alive(router: tuple[str, ...]) -> None:
    """When the relay drops liveliness events (the loop lagged), a query puts membership right."""
    cfg = BusConfig(connect=router)
    async with Bus("m", "a", cfg) as a, Bus("m", "b", cfg):
        assert await a.membership.wait_for({"b"}, 5) == frozenset()
        a.membership.update("b", False)  # as if b's arrival had been among the dropped events
        a.liveliness.lost_track(1)
        assert await a.membership.wait_for({"b"}, 5) == frozenset()
        assert a.counters.members_dropped == 1


async def test_an_answer_without_this_robots_own_token_is_asked_again(router: tuple[str, ...]) -> None:
    """A membership query whose answer lacks this robot's own token (cut short) is not applied but
    asked again: nobody vanishes."""
    cfg = BusConfig(connect=router)
    async with Bus("m", "a", cfg) as a, Bus("m", "b", cfg):
        assert await a.membership.wait_for({"b"}, 5) == frozenset()
        live = a.liveliness
        real = live._present_robots
        cut_short: list[set[str]] = [set()]  # the first answer: nothing, as when the query's time ran out
        live._present_robots = lambda: cut_short.pop() if cut_short else real()  # type: ignore[method-assign]
        changes: list[tuple[str, bool]] = []
        a.membership.subscribe(lambda r, j: changes.append((r, j)))
        live.lost_track(1)
        await until(lambda: live._resync is None, within=10)
        await until(lambda: live._settle is None, within=5)  # a vanishing would have settled by now
        assert cut_short == [] and changes == [] and {"a", "b"} <= a.alive()
