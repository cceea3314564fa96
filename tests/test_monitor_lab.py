"""The monitor in lab mode: an operator certificate may subscribe to the whole mission, never publish."""

from __future__ import annotations

import asyncio
import json
import time
from collections.abc import AsyncIterator
from pathlib import Path

import pytest
import zenoh

from bite.bus import Bus, BusConfig, DecisionRecord, Event, RobotState, Router, free_port
from bite.deploy import client_config, make_certs, router_config
from bite.monitor import tap_events
from bite.spec import load_team

from conftest import FORMATION

pytest.importorskip("cryptography")
TEAM = load_team(FORMATION)
M = TEAM.spec.mission


@pytest.fixture(scope="module")
def pki(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A lab CA with router, robots a, b, c, the operator and an intruder nobody names."""
    root = tmp_path_factory.mktemp("pki")
    make_certs(root, [*TEAM.robots, "intruder"])
    return root


@pytest.fixture
async def secured(pki: Path, tmp_path: Path) -> AsyncIterator[str]:
    """The generated lab router on a free loopback port; yields the client endpoint."""
    port = free_port()
    path = tmp_path / "router.json5"
    path.write_text(json.dumps(router_config(TEAM, str(pki), [f"tls/127.0.0.1:{port}"])))
    async with Router(config_file=str(path)):
        yield f"tls/localhost:{port}"


def config_file(tmp_path: Path, name: str, cfg: dict[str, object]) -> BusConfig:
    path = tmp_path / f"{name}.json5"
    path.write_text(json.dumps(cfg))
    return BusConfig(config_file=str(path))


def kind(ev: Event) -> str:
    return ev.kind if ev.message is None else type(ev.message).__name__


async def collect(
    events: AsyncIterator[Event], seen: list[Event], done: asyncio.Event, want: set[str], count: int = 1
) -> None:
    """Append events; set ``done`` once each kind in ``want`` (a type name, or joined) was seen ``count`` times."""
    async for ev in events:
        seen.append(ev)
        if all(sum(kind(e) == k for e in seen) >= count for k in want):
            done.set()


async def test_the_operator_sees_states_decisions_protocol_traffic_and_membership(
    pki: Path, secured: str, tmp_path: Path
) -> None:
    """Allow: the operator's tap (subscribe-only rule) receives a robot's state, decision, messages and token."""
    operator = config_file(tmp_path, "operator", client_config("operator", str(pki), [secured]))
    robot = config_file(tmp_path, "a", client_config("a", str(pki), [secured]))
    seen: list[Event] = []
    got = asyncio.Event()
    want = {"joined", "RobotState", "DecisionRecord", "Done"}
    from bite.interactions.s3 import Done

    async with asyncio.timeout(30), asyncio.TaskGroup() as tg:
        watcher = tg.create_task(collect(tap_events(M, operator), seen, got, want))
        async with Bus(M, "a", robot) as bus:
            while not got.is_set():  # re-send while the routes settle; each round is one of each
                bus.publish_state(RobotState(sender="a", status="running", stack=["get_ready"]), final=True)
                bus.publish_decision(
                    DecisionRecord(sender="a", instance="i", point="get_ready", kind="decide", protocol="SF1",
                                   subteam="team", members=["a"], result="triangle")
                )  # fmt: skip
                bus.publish(bus.keys.step("team", "i", "s3.done", "a"), Done(sender="a", instance="i"))
                try:
                    await asyncio.wait_for(got.wait(), 0.2)
                except TimeoutError:
                    pass
        watcher.cancel()
    assert want <= {kind(e) for e in seen}


def test_the_operator_cannot_publish_anything(pki: Path, tmp_path: Path) -> None:
    """Deny: the operator's puts and token reach no one (another operator session watches); a robot's do."""
    port = free_port()
    path = tmp_path / "router.json5"
    path.write_text(json.dumps(router_config(TEAM, str(pki), [f"tls/127.0.0.1:{port}"])))
    endpoint = f"tls/localhost:{port}"
    with Router(config_file=str(path)):
        a = zenoh.open(_z(client_config("a", str(pki), [endpoint])))
        op = zenoh.open(_z(client_config("operator", str(pki), [endpoint])))
        watch = zenoh.open(_z(client_config("operator", str(pki), [endpoint])))  # a second monitor
        heard: list[str] = []
        tokens: list[str] = []
        subs = [
            watch.declare_subscriber(f"bite/{M}/**", lambda s: heard.append(str(s.key_expr))),
            watch.liveliness().declare_subscriber(f"bite/{M}/alive/*", lambda s: tokens.append(str(s.key_expr))),
        ]
        try:
            decision = f"bite/{M}/robot/a/decision"
            _until(lambda: decision in heard, lambda: a.put(decision, b"a robot reports its decision"))
            token = op.liveliness().declare_token(f"bite/{M}/alive/operator")
            forged = (f"bite/{M}/robot/a/state", f"bite/{M}/robot/a/decision", f"bite/{M}/team/team/i/s/a")
            for key in forged:
                op.put(key, b"operators only watch")
            time.sleep(0.1)  # a moment for a put that has no marker behind it (as in test_deploy's grace)
            heard.clear()
            marker = f"bite/{M}/team/team/inform/a"
            a.put(marker, b"marker after the operator's puts")
            _until(lambda: marker in heard)
            a_token = a.liveliness().declare_token(f"bite/{M}/alive/a")
            _until(lambda: f"bite/{M}/alive/a" in tokens)
            assert heard == [marker], heard  # none of the operator's three puts
            assert f"bite/{M}/alive/operator" not in tokens
            token.undeclare()
            a_token.undeclare()
        finally:
            for s in subs:
                s.undeclare()
            for session in (a, op, watch):
                session.close()


async def test_a_certificate_no_policy_names_sees_nothing(pki: Path, secured: str, tmp_path: Path) -> None:
    """Deny: an intruder's tap opens (the CA signed it) but receives none of the robot's traffic."""
    intruder = config_file(tmp_path, "intruder", client_config("intruder", str(pki), [secured]))
    operator = config_file(tmp_path, "operator", client_config("operator", str(pki), [secured]))
    robot = config_file(tmp_path, "a", client_config("a", str(pki), [secured]))
    bad: list[Event] = []
    good: list[Event] = []
    got = asyncio.Event()
    async with asyncio.timeout(30), asyncio.TaskGroup() as tg:
        sneak = tg.create_task(collect(tap_events(M, intruder), bad, asyncio.Event(), {"never"}))
        # five states through the router to the operator: time enough for the intruder's
        # subscription to be in place, had the router let it subscribe
        watch = tg.create_task(collect(tap_events(M, operator), good, got, {"RobotState"}, count=5))
        async with Bus(M, "a", robot) as bus:
            while not got.is_set():
                bus.publish_state(RobotState(sender="a", status="running", seq=len(good)), final=True)
                try:
                    await asyncio.wait_for(got.wait(), 0.2)
                except TimeoutError:
                    pass
        sneak.cancel()
        watch.cancel()
    assert bad == []


def test_lab_config_writes_the_operators_client_config(tmp_path: Path) -> None:
    """bite deploy lab-config also writes operator.json5, a client with the operator's certificate."""
    from typer.testing import CliRunner

    from bite_cli.main import app

    result = CliRunner().invoke(app, ["deploy", "lab-config", str(FORMATION), "--out", str(tmp_path), "--certs", "c"])
    assert result.exit_code == 0, result.output
    tls = json.loads((tmp_path / "operator.json5").read_text())["transport"]["link"]["tls"]
    assert tls["connect_certificate"] == "c/operator.pem" and tls["enable_mtls"] is True
    router = json.loads((tmp_path / "router.json5").read_text())["access_control"]
    (policy,) = [p for p in router["policies"] if p["subjects"] == ["operators"]]
    watch = {r["id"]: r for r in router["rules"]}["operators-watch"]
    assert "operators-watch" in policy["rules"] and "put" not in watch["messages"]


def _z(cfg: dict[str, object]) -> zenoh.Config:
    z = zenoh.Config()
    for key, value in _flatten(cfg).items():
        z.insert_json5(key, json.dumps(value))
    return z


def _flatten(d: dict[str, object], prefix: str = "") -> dict[str, object]:
    out: dict[str, object] = {}
    for k, v in d.items():
        key = f"{prefix}/{k}" if prefix else k
        if isinstance(v, dict):
            out.update(_flatten(v, key))
        else:
            out[key] = v
    return out


def _until(check: object, again: object = None, within: float = 5.0) -> None:
    """Wait (bounded) for ``check()``, calling ``again()`` between looks (re-sending while routes settle)."""
    deadline = time.monotonic() + within
    while not check():  # type: ignore[operator]
        if time.monotonic() > deadline:
            raise AssertionError("never happened")
        if again is not None:
            again()  # type: ignore[operator]
        time.sleep(0.05)
