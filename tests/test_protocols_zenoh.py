"""Every protocol of the library over real Zenoh: three agents, own sessions, one router; agreement."""

from __future__ import annotations

import asyncio

import pytest

from bite.bus import Bus, BusConfig
from bite.interactions import BUILTIN, Library, load
from bite.kernel import Control

from kernel_helpers import Results, point_control

ROBOTS = ["a", "b", "c"]


@pytest.mark.parametrize("protocol", [*sorted(BUILTIN), "my_protocols:LAST", "my_protocols:WISH"])
async def test_protocol_agrees_over_zenoh(protocol: str, router: tuple[str, ...]) -> None:
    """All members commit the same valid result, without falling back, over real Zenoh."""
    buses = [Bus("proto", r, BusConfig(connect=router)) for r in ROBOTS]
    await asyncio.gather(*(b.start() for b in buses))
    try:
        for b in buses:
            assert await b.membership.wait_for(ROBOTS, 10) == frozenset()
        obs = Results()
        attrs = {"a": {"color": "pink"}, "b": {"color": "blue"}, "c": {"color": "yellow"}}
        controls = [
            point_control(protocol, ROBOTS, r, b, obs, attributes=attrs) for r, b in zip(ROBOTS, buses, strict=True)
        ]
        async with asyncio.timeout(15):
            await asyncio.gather(*(c.run() for c in controls))
    finally:
        await asyncio.gather(*(b.close() for b in buses))
    outcomes = {r: o for r, (_, o) in obs.results.items()}
    assert outcomes == dict.fromkeys(ROBOTS, "ok")
    results = [res for res, _ in obs.results.values()]
    assert results[0] == results[1] == results[2]  # agreement
    kind = load(protocol).kind
    if kind == "allocate":
        assert sorted(results[0].assignment.values()) == ["f", "g", "l"]  # type: ignore[union-attr]
    elif kind == "decide":
        assert results[0].choice in ("x", "y")  # type: ignore[union-attr]
    if protocol == "my_protocols:LAST":  # the user's protocol, loaded from outside the package
        assert results[0].choice == "y"  # type: ignore[union-attr]
    if protocol == "my_protocols:WISH":  # its message class was only declared, never registered
        assert results[0].choice == "y"  # type: ignore[union-attr]


TALKING = sorted(n for n in BUILTIN if load(n).talks)


async def _team(router: tuple[str, ...]) -> list[Bus]:
    buses = [Bus("fault", r, BusConfig(connect=router)) for r in ROBOTS]
    await asyncio.gather(*(b.start() for b in buses))
    for b in buses:
        assert await b.membership.wait_for(ROBOTS, 10) == frozenset()
    return buses


def _control(protocol: str, robot: str, bus: Bus, obs: Results) -> Control:
    attrs = {"a": {"color": "pink"}, "b": {"color": "blue"}, "c": {"color": "yellow"}}
    return point_control(
        protocol, ROBOTS, robot, bus, obs, resolve=Library({protocol: 1.0, "SF2": 1.0}), attributes=attrs
    )


@pytest.mark.parametrize("protocol", TALKING)
async def test_protocol_ends_when_a_member_dies_mid_protocol(protocol: str, router: tuple[str, ...]) -> None:
    """Member c's link dies once it has opened the decision: a and b still end within the timeout, alike."""
    buses = await _team(router)
    opened = asyncio.Event()
    real_open = buses[2].open

    def open_and_signal(subteam: str, instance: str):  # type: ignore[no-untyped-def]
        ch = real_open(subteam, instance)
        if "~" in instance and instance.count("~") == 2:  # the point's own instance, not a nested one
            opened.set()
        return ch

    buses[2].open = open_and_signal  # type: ignore[method-assign]
    obs = Results()
    try:
        survivors = asyncio.gather(
            *(_control(protocol, r, b, obs).run() for r, b in zip(ROBOTS[:2], buses[:2], strict=True))
        )
        victim = asyncio.get_running_loop().create_task(_control(protocol, "c", buses[2], obs).run())
        await asyncio.wait_for(opened.wait(), 10)
        victim.cancel()
        await asyncio.gather(victim, return_exceptions=True)
        await buses[2].close()  # its liveliness token goes, as when its process is killed
        async with asyncio.timeout(1.0 * 3 + 5):  # the protocol's (and SF2's) timeouts, and slack
            await survivors
    finally:
        await asyncio.gather(*(b.close() for b in buses))
    assert set(obs.results) >= {"a", "b"}  # both survivors ended, within the bound
    ra, rb = obs.results["a"][0], obs.results["b"][0]
    if protocol in AGREE_UNDER_CRASH:
        assert ra == rb  # the survivors adopt the (surviving) caller's announcement
    # SF3, SF5, SF6, SF8 are one-round exchanges: a member that spoke and then died may be counted
    # by one survivor and not the other (their docstrings say so), so only termination is promised


AGREE_UNDER_CRASH = {"S1", "S2", "S3", "SF4", "SF9"}


@pytest.mark.parametrize("protocol", TALKING)
async def test_protocol_ends_within_its_timeout_when_a_member_is_slow(protocol: str, router: tuple[str, ...]) -> None:
    """Member c is alive but never answers: a and b end by the timeout, with the protocol's fallback."""
    buses = await _team(router)
    obs = Results()
    try:
        async with asyncio.timeout(1.0 * 3 + 5):
            await asyncio.gather(
                *(_control(protocol, r, b, obs).run() for r, b in zip(ROBOTS[:2], buses[:2], strict=True))
            )
    finally:
        await asyncio.gather(*(b.close() for b in buses))
    outcomes = [str(obs.results[r][1]) for r in ("a", "b")]
    if protocol == "SF4":  # only the leader (a) speaks: nobody waits for c
        assert outcomes == ["ok", "ok"]
    else:  # every other talking protocol waits for every live member, so it times out and falls back
        assert all(o.startswith("fallback") for o in outcomes), outcomes
    assert obs.results["a"][0] == obs.results["b"][0]  # the fallbacks are the same local rule
