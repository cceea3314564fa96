"""Every protocol of the library over real Zenoh: three agents, own sessions, one router; agreement."""

from __future__ import annotations

import asyncio

import pytest

from bite.bus import Bus, BusConfig
from bite.interactions import BUILTIN, Library, load
from bite.kernel import Behavior, BehaviorGraph, Control, Observer, Point, TeamHierarchy

ROBOTS = ["a", "b", "c"]


class Results(Observer):
    def __init__(self) -> None:
        self.results: dict[str, object] = {}

    def interaction_ended(self, control, ctx, seconds, outcome) -> None:  # type: ignore[no-untyped-def]
        if control.depth == 0:
            self.results[control.me] = (ctx.result, outcome)


class Instant:
    def __init__(self, frame: object) -> None:
        pass

    async def run(self) -> None:
        return None

    async def stop(self) -> None:
        return None


def graph_for(protocol: str) -> BehaviorGraph:
    kind = load(protocol).kind
    if kind == "decide":
        return BehaviorGraph(
            [
                Behavior("s", team=True, next=("x", "y"), points={"decide": Point("decide", protocol)}),
                Behavior("x"),
                Behavior("y"),
            ],
            "s",
        )
    if kind == "allocate":
        kids = ("l", "f", "g")
        return BehaviorGraph(
            [
                Behavior("s", team=True, children=kids, points={"allocate": Point("allocate", protocol)}),
                *(Behavior(k) for k in kids),
            ],
            "s",
        )
    return BehaviorGraph(
        [Behavior("s", team=True, children=("w",), points={"terminate": Point("terminate", protocol)}), Behavior("w")],
        "s",
    )


@pytest.mark.parametrize("protocol", sorted(BUILTIN))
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
            Control(
                graph_for(protocol),
                TeamHierarchy(ROBOTS),
                r,
                resolve=Library(),
                atomic=Instant,
                channels=b,
                observer=obs,
                alive=b.alive,
                attributes=attrs,
            )
            for r, b in zip(ROBOTS, buses, strict=True)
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
