"""The read-only tap: a mission's states, decisions and membership, seen over real Zenoh."""

from __future__ import annotations

import asyncio

import zenoh

from bite.bus import Bus, BusConfig, DecisionRecord, RobotState
from bite.bus.tap import Event, Tap


async def test_the_tap_sees_states_decisions_membership_and_counts_garbage(router: tuple[str, ...]) -> None:
    """A tap yields joined/left, a robot's state and decision record, and drops garbage with a count."""
    cfg = BusConfig(connect=router)
    seen: list[Event] = []
    async with Tap("m", cfg) as tap:

        async def collect(until: int) -> None:
            async for ev in tap.events():
                seen.append(ev)
                if len(seen) >= until:
                    return

        async with Bus("m", "a", cfg) as bus:
            bus.publish_state(RobotState(sender="a", status="running", stack=["root"]), final=True)
            bus.publish_decision(
                DecisionRecord(sender="a", instance="i1", point="p", kind="decide", protocol="SF1", subteam="team")
            )
            bus.session.put(bus.keys.state("a"), b"\xff\x00 not msgpack", priority=zenoh.Priority.DATA_HIGH)
            bus.publish(bus.keys.state("a"), RobotState(sender="a", status="done"), priority="high", monitoring=True)
            async with asyncio.timeout(10):
                await collect(4)
        async with asyncio.timeout(10):
            await collect(5)
    kinds = [(e.kind, e.robot) for e in seen]
    # liveliness and data come through separate subscribers: "joined" may trail the first message
    assert kinds.index(("joined", "a")) < kinds.index(("left", "a"))
    msgs = [e.message for e in seen if e.message is not None]
    assert [type(m).__name__ for m in msgs] == ["RobotState", "DecisionRecord", "RobotState"]
    assert isinstance(msgs[1], DecisionRecord) and msgs[1].protocol == "SF1"
    assert tap.malformed == 1
