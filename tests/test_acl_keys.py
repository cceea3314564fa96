"""The lab ACL and the key scheme are one: every key a real mission uses is allowed to exactly its robot."""

from __future__ import annotations

import asyncio
import contextlib
from typing import Any

import pytest
import zenoh

from bite.agent.assembly import open_agent
from bite.agent.config import agent_config
from bite.bus import BusConfig, Keys, RobotState, Router, Tap
from bite.deploy import router_config
from bite.robots import KinematicWorld
from bite.spec import load_team

from conftest import FORMATION


def allowed(acl: dict[str, Any], subject_robot: str, message: str) -> list[str]:
    """The key expressions the ACL lets ``subject_robot`` send ``message`` on (ingress at the router)."""
    rules = {r["id"]: r for r in acl["rules"]}
    out: list[str] = []
    for policy in acl["policies"]:
        if f"robot-{subject_robot}" not in policy["subjects"]:
            continue
        for rid in policy["rules"]:
            rule = rules[rid]
            if rule["permission"] == "allow" and "ingress" in rule["flows"] and message in rule["messages"]:
                out += rule["key_exprs"]
    return out


def covers(exprs: list[str], key: str) -> bool:
    k = zenoh.KeyExpr(key)
    return any(zenoh.KeyExpr(e).includes(k) for e in exprs)


@pytest.mark.parametrize("config", ["vote", "market"])
async def test_every_key_of_a_real_mission_is_allowed_to_exactly_its_robot(config: str) -> None:
    """A mission's published keys and tokens (seen by a tap) pass the generated ACL for their robot only."""
    team = load_team(FORMATION, config)
    world = KinematicWorld(speed=20.0)
    published: set[tuple[str, str]] = set()  # (key, robot)
    tokens: set[tuple[str, str]] = set()
    final: set[str] = set()  # robots whose final state the tap has seen
    all_final = asyncio.Event()
    async with Router() as router:
        async with Tap(team.spec.mission, BusConfig(connect=router.endpoints)) as tap:

            async def watch() -> None:
                async for ev in tap.events():
                    if ev.kind == "message" and ev.message is not None:
                        published.add((ev.key, ev.message.sender))
                        if isinstance(ev.message, RobotState) and ev.message.status in ("done", "failed"):
                            final.add(ev.message.sender)
                            if final >= set(team.robots):
                                all_final.set()
                    elif ev.kind == "joined":
                        tokens.add((ev.key, ev.robot))

            async with contextlib.AsyncExitStack() as stack, asyncio.TaskGroup() as tg:
                watcher = tg.create_task(watch())
                agents = []
                for r in team.robots:
                    cfg = agent_config(
                        spec=team.file, robot=r, configuration=config, bus={"connect": list(router.endpoints)}, speed=20
                    )
                    agents.append(await stack.enter_async_context(open_agent(cfg, team, world=world)))
                ticker = tg.create_task(world.run())
                async with asyncio.timeout(60):
                    reports = await asyncio.gather(*(a.run() for a in agents))
                async with asyncio.timeout(10):  # every robot's final state, the last it publishes
                    await all_final.wait()
                ticker.cancel()
                watcher.cancel()
    assert [r.status for r in reports] == ["done"] * 3, [r.error for r in reports]
    acl = router_config(team, "certs")["access_control"]
    kinds = {key.split("/")[2] for key, _ in published}
    assert {"team", "robot"} <= kinds
    assert any("/decision" in k for k, _ in published) and any("/inform/" in k for k, _ in published)
    for key, robot in published:
        assert covers(allowed(acl, robot, "put"), key), f"{robot} may not put {key}"
        for other in team.robots:
            if other != robot:
                assert not covers(allowed(acl, other, "put"), key), f"{other} may put {key}, which is {robot}'s"
    assert {r for _, r in tokens} == set(team.robots)
    for key, robot in tokens:
        assert covers(allowed(acl, robot, "liveliness_token"), key)
        assert all(not covers(allowed(acl, o, "liveliness_token"), key) for o in team.robots if o != robot)
    # and nothing more: a robot may put on its own shapes of the scheme, each of which some robot
    # uses (the caller of a vote sends no ballot, so not every robot uses its inbox shape)
    keys = Keys(team.spec.mission)
    for robot in team.robots:
        assert sorted(allowed(acl, robot, "put")) == sorted(keys.published_by(robot))
    for i, expr in enumerate(keys.published_by(team.robots[0])):
        assert any(covers([keys.published_by(r)[i]], k) for k, r in published), f"nothing uses {expr}'s shape"
