"""Deployments: the secured router (mutual TLS, ACL) on loopback, the lint, compose and Dockerfile."""

from __future__ import annotations

import asyncio
import contextlib
import copy
import json
import shlex
import time
from collections.abc import AsyncIterator, Iterator
from pathlib import Path
from typing import Any

import pytest
import typer
import yaml
import zenoh

from bite.agent.assembly import open_agent
from bite.agent.config import agent_config
from bite.bus import BusConfig, Router, free_port, open_session
from bite.bus.lint import lint_config
from bite.deploy import ZENOH_VERSION, client_config, make_certs, router_config
from bite.errors import PeerLostError
from bite.robots import KinematicWorld
from bite.spec import load_team
from bite_cli.agent import app as agent_app

from conftest import FORMATION, ROOT

pytest.importorskip("cryptography")
TEAM = load_team(FORMATION)
M = TEAM.spec.mission


@pytest.fixture(scope="module")
def pki(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A lab CA with router, robot (a, b, c), operator and intruder certificates; and a foreign CA."""
    root = tmp_path_factory.mktemp("pki")
    make_certs(root / "lab", [*TEAM.robots, "intruder"], routers=("router", "room2"))
    make_certs(root / "foreign", ["a"])
    return root


@pytest.fixture
def secured(pki: Path, tmp_path: Path) -> Iterator[str]:
    """A bite router with the lab config on a free loopback port; yields the client endpoint."""
    port = free_port()
    cfg = router_config(TEAM, str(pki / "lab"), [f"tls/127.0.0.1:{port}"])
    path = tmp_path / "router.json5"
    path.write_text(json.dumps(cfg))
    with Router(config_file=str(path)):
        yield f"tls/localhost:{port}"


def client(pki: Path, endpoint: str, who: str | None, ca: str = "lab") -> zenoh.Session:
    """A raw zenoh client of the secured router, as robot ``who`` (None: no certificate)."""
    if who is None:
        cfg = client_config("a", str(pki / "lab"), [endpoint])
        del (
            cfg["transport"]["link"]["tls"]["connect_certificate"],
            cfg["transport"]["link"]["tls"]["connect_private_key"],
        )
        cfg["transport"]["link"]["tls"]["enable_mtls"] = False
    else:
        cfg = client_config(who, str(pki / ca), [endpoint])
    z = zenoh.Config()
    for key, value in _flatten(cfg).items():
        z.insert_json5(key, json.dumps(value))
    return zenoh.open(z)


def _flatten(d: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in d.items():
        key = f"{prefix}/{k}" if prefix else k
        if isinstance(v, dict):
            out.update(_flatten(v, key))
        else:
            out[key] = v
    return out


class Raw:
    """Raw zenoh clients of the secured routers; their subscribers and sessions close at teardown."""

    def __init__(self, pki: Path) -> None:
        self.pki = pki
        self.sessions: list[zenoh.Session] = []
        self.subs: list[Any] = []

    def client(self, endpoint: str, who: str) -> zenoh.Session:
        s = client(self.pki, endpoint, who)
        self.sessions.append(s)
        return s

    def heard(self, session: zenoh.Session, key: str) -> list[str]:
        """Start collecting the keys of samples under ``key`` (a list that fills in the background)."""
        got: list[str] = []
        self.subs.append(session.declare_subscriber(key, lambda s: got.append(str(s.key_expr))))
        return got

    def close(self) -> None:
        for sub in self.subs:
            sub.undeclare()
        for s in self.sessions:
            s.close()


@pytest.fixture
def raw(pki: Path) -> Iterator[Raw]:
    r = Raw(pki)
    try:
        yield r
    finally:
        r.close()


def grace() -> None:
    """A moment for a message that has no marker behind it to arrive if the router let it through."""
    time.sleep(0.1)


def arrives(got: list[str], key: str, put: Any = None, within: float = 5.0) -> None:
    """Wait (bounded) until ``key`` shows in ``got``, re-sending it with ``put`` while routes settle.

    Used as a marker: a publisher's messages arrive in order, so once its marker has arrived,
    anything it sent before and that the router let through has arrived too.
    """
    deadline = time.monotonic() + within
    while key not in got:
        if time.monotonic() > deadline:
            raise AssertionError(f"{key} never arrived (got {got})")
        if put is not None:
            put(key, b"marker")
        time.sleep(0.05)


def test_clients_without_a_lab_certificate_are_refused(pki: Path, secured: str) -> None:
    """No certificate, or one from another CA, cannot connect; a lab robot can."""
    with pytest.raises(zenoh.ZError):
        client(pki, secured, None)
    with pytest.raises(zenoh.ZError):
        client(pki, secured, "a", ca="foreign")
    client(pki, secured, "a").close()


def test_bite_reports_a_refused_connection_clearly(pki: Path, secured: str, tmp_path: Path) -> None:
    """Through bite, the refusal is a PeerLostError naming the endpoint."""
    path = tmp_path / "foreign-a.json5"
    path.write_text(json.dumps(client_config("a", str(pki / "foreign"), [secured])))
    with pytest.raises(PeerLostError, match="cannot open a zenoh client session"):
        open_session(BusConfig(config_file=str(path)))


def test_a_robot_speaks_only_for_itself(secured: str, raw: Raw) -> None:
    """Rule <robot>-speaks-for-itself: a's puts under its own keys arrive; under b's keys they do not."""
    a, b = raw.client(secured, "a"), raw.client(secured, "b")
    got = raw.heard(b, f"bite/{M}/team/**")  # the team's keys, as bite subscribes to them
    got_state = raw.heard(b, f"bite/{M}/robot/*/state/**")
    arrives(got, f"bite/{M}/team/team/probe/s/a", a.put)
    arrives(got_state, f"bite/{M}/robot/a/state/team", a.put)
    for key in (f"bite/{M}/team/team/x/s/b", f"bite/{M}/team/team/inform/b", f"bite/{M}/robot/b/state/team"):
        a.put(key, b"forged")
    a.put(f"bite/{M}/team/team/inform/a", b"ok")
    arrives(got, f"bite/{M}/team/team/inform/a")
    assert not [k for k in got + got_state if k.endswith("/b") or "/b/" in k]  # nothing under b's keys got through


def test_liveliness_only_under_its_own_id(secured: str, raw: Raw) -> None:
    """Rule <robot>-alive: a's token under its own id is seen; a token claiming b's id is not."""
    a, b = raw.client(secured, "a"), raw.client(secured, "b")
    seen: list[str] = []
    raw.subs.append(
        b.liveliness().declare_subscriber(f"bite/{M}/alive/*", lambda s: seen.append(str(s.key_expr)), history=True)
    )
    forged = a.liveliness().declare_token(f"bite/{M}/alive/c")
    own = a.liveliness().declare_token(f"bite/{M}/alive/a")
    arrives(seen, f"bite/{M}/alive/a")
    assert seen == [f"bite/{M}/alive/a"]
    own.undeclare()
    forged.undeclare()


def test_team_traffic_reaches_subscribers_and_operators(secured: str, raw: Raw) -> None:
    """Rules listen-to-team and hear-team: robots and operators hear the team; operators cannot speak."""
    a, c, op = raw.client(secured, "a"), raw.client(secured, "c"), raw.client(secured, "operator")
    got_c, got_c_state = raw.heard(c, f"bite/{M}/team/**"), raw.heard(c, f"bite/{M}/robot/*/state/**")
    got_op = raw.heard(op, f"bite/{M}/robot/*/state/**")
    arrives(got_c, f"bite/{M}/team/team/x/s/a", a.put)  # robots hear the team
    arrives(got_op, f"bite/{M}/robot/a/state/team", a.put)  # operators hear the robots' states
    op.put(f"bite/{M}/robot/b/state/team", b"operators only listen")
    a.put(f"bite/{M}/robot/a/state/team", b"marker after")
    arrives(got_c_state, f"bite/{M}/robot/a/state/team")
    grace()  # the operator is another publisher: its (denied) put has no marker to wait on
    assert f"bite/{M}/robot/b/state/team" not in got_c_state


def test_an_inbox_reaches_its_robot_alone(secured: str, raw: Raw) -> None:
    """Rule <robot>-hears-team allows b's ballot to a's inbox to a and operators, and denies it to c."""
    a, b, c = raw.client(secured, "a"), raw.client(secured, "b"), raw.client(secured, "c")
    op = raw.client(secured, "operator")
    got_a, got_c, got_op = (raw.heard(s, f"bite/{M}/team/**") for s in (a, c, op))  # c listens to everything
    ballot = f"bite/{M}/team/team/to/a/x~decide~1/s1.ballot/b"
    arrives(got_a, ballot, b.put)  # allowed: to its recipient...
    arrives(got_op, ballot, b.put)  # ...and to the operators' monitors
    b.put(f"bite/{M}/team/team/to/a/x~decide~1/s1.ballot/c", b"forged")  # b speaking for c: denied
    marker = f"bite/{M}/team/team/x~decide~1/s1.call/b"  # sent to all, after the ballots
    arrives(got_c, marker, b.put)
    arrives(got_a, marker)
    assert ballot not in got_c  # denied: c hears what is sent to all, not a's inbox
    assert f"bite/{M}/team/team/to/a/x~decide~1/s1.ballot/c" not in got_a


def test_a_new_member_asks_its_subteam_and_hears_answers_under_the_answerers_own_keys(secured: str, raw: Raw) -> None:
    """Rules ask-team and <robot>-answers: b's question on a subteam reaches a's queryable and a's
    answer under its own key comes back; an answer a makes under c's key does not."""
    a, b = raw.client(secured, "a"), raw.client(secured, "b")
    mine, forged = f"bite/{M}/team/a+b/x~decide~1/sf8.vote/a", f"bite/{M}/team/a+b/x~decide~1/sf8.vote/c"

    def answer(query: zenoh.Query) -> None:
        query.reply(forged, b"forged")
        query.reply(mine, b"mine")
        query.drop()  # type: ignore[no-untyped-call]

    raw.subs.append(a.declare_queryable(f"bite/{M}/team/a+b/**", answer, complete=False))
    got: list[str] = []
    deadline = time.monotonic() + 5.0
    while mine not in got:  # the queryable's declaration may still be on its way to the router
        assert time.monotonic() < deadline, f"no answer came (got {got})"
        replies = b.get(f"bite/{M}/team/a+b/**?from=b", consolidation=zenoh.ConsolidationMode.NONE, timeout=1.0)
        got += [str(r.ok.key_expr) for r in replies if r.ok is not None]
    assert forged not in got  # the forged answer, made before the good one, was dropped at the router


def test_default_deny_for_a_certificate_no_policy_names(secured: str, raw: Raw) -> None:
    """A lab certificate that no subject names ("intruder") may connect but neither speaks nor hears."""
    a, b, intruder = raw.client(secured, "a"), raw.client(secured, "b"), raw.client(secured, "intruder")
    got_intruder = raw.heard(intruder, f"bite/{M}/team/**")
    got_a = raw.heard(a, f"bite/{M}/team/**")
    arrives(got_a, f"bite/{M}/team/team/x/s/b", b.put)  # the router carries b's traffic to a...
    intruder.put(f"bite/{M}/team/team/x/s/intruder", b"noise")
    grace()  # ...but not the intruder's (no marker of its own can pass), nor a's to the intruder:
    assert f"bite/{M}/team/team/x/s/intruder" not in got_a
    assert f"bite/{M}/team/team/x/s/b" not in got_intruder


def test_routers_meshed_across_rooms_carry_the_team(pki: Path, tmp_path: Path, raw: Raw) -> None:
    """Two secured routers trunked over mutual TLS: a robot in each room hears the other; forgeries still stop."""
    p1, p2 = free_port(), free_port()
    certs = str(pki / "lab")
    room1 = router_config(TEAM, certs, [f"tls/127.0.0.1:{p1}"], trunk=["room2"])
    room2 = router_config(TEAM, certs, [f"tls/127.0.0.1:{p2}"], [f"tls/localhost:{p1}"], name="room2", trunk=["router"])
    (tmp_path / "r1.json5").write_text(json.dumps(room1))
    (tmp_path / "r2.json5").write_text(json.dumps(room2))
    assert lint_config(str(tmp_path / "r2.json5")) == []
    with Router(config_file=str(tmp_path / "r1.json5")), Router(config_file=str(tmp_path / "r2.json5")):
        a, b = raw.client(f"tls/localhost:{p1}", "a"), raw.client(f"tls/localhost:{p2}", "b")
        got = raw.heard(b, f"bite/{M}/team/**")
        arrives(got, f"bite/{M}/team/team/x/s/a", a.put, within=10)  # across the hall
        a.put(f"bite/{M}/team/team/x/s/c", b"forged")
        a.put(f"bite/{M}/team/team/y/s/a", b"marker")
        arrives(got, f"bite/{M}/team/team/y/s/a")
        assert f"bite/{M}/team/team/x/s/c" not in got


@pytest.fixture
async def secured_async(pki: Path, tmp_path: Path) -> AsyncIterator[tuple[str, Path]]:
    port = free_port()
    path = tmp_path / "router.json5"
    path.write_text(json.dumps(router_config(TEAM, str(pki / "lab"), [f"tls/127.0.0.1:{port}"])))
    async with Router(config_file=str(path)):
        yield f"tls/localhost:{port}", tmp_path


@pytest.mark.slow
async def test_three_robot_mission_through_the_secured_router(pki: Path, secured_async: tuple[str, Path]) -> None:
    """The formation mission completes with every agent on mutual TLS through the ACL'd router."""
    endpoint, folder = secured_async
    world = KinematicWorld(speed=20.0)
    async with contextlib.AsyncExitStack() as stack:
        agents = []
        for r in TEAM.robots:
            path = folder / f"agent-{r}.json5"
            path.write_text(json.dumps(client_config(r, str(pki / "lab"), [endpoint])))
            cfg = agent_config(spec=TEAM.file, robot=r, bus={"zenoh_config": str(path)}, speed=20.0)
            agents.append(await stack.enter_async_context(open_agent(cfg, TEAM, world=world)))
        async with asyncio.timeout(60), asyncio.TaskGroup() as tg:
            ticker = tg.create_task(world.run())
            reports = await asyncio.gather(*(a.run() for a in agents))
            ticker.cancel()
    assert [r.status for r in reports] == ["done"] * 3, [r.error for r in reports]


# -- bite deploy check ------------------------------------------------------------------------------


def _lint(cfg: dict[str, Any], tmp_path: Path) -> list[str]:
    path = tmp_path / "c.json5"
    path.write_text(json.dumps(cfg))
    return lint_config(str(path))


SECURE = router_config(TEAM, "certs")


def test_the_shipped_lab_config_passes_the_lint() -> None:
    """deployments/lab/router.json5 is what the generator writes, and it passes."""
    assert lint_config(str(ROOT / "deployments" / "lab" / "router.json5")) == []
    assert lint_config_dict_equal()


def lint_config_dict_equal() -> bool:
    shipped = json.loads((ROOT / "deployments" / "lab" / "router.json5").read_text())
    return shipped == router_config(TEAM, "deployments/lab/certs")


@pytest.mark.parametrize(
    ("change", "needle"),
    [
        (lambda c: c["scouting"]["multicast"].update(enabled=True), "multicast scouting is on"),
        (lambda c: c["listen"].update(endpoints=["tcp/0.0.0.0:7447"]), "tcp/0.0.0.0:7447 is not encrypted"),
        (lambda c: c["transport"]["link"]["tls"].update(enable_mtls=False), "mutual TLS is off"),
        (lambda c: c["access_control"].update(enabled=False), "no access control"),
        (lambda c: c["access_control"].update(default_permission="allow"), "not deny"),
        (lambda c: c["access_control"]["subjects"][0].update(cert_common_names=["*"]), "wildcard subject"),
        (lambda c: c["transport"]["link"].pop("rx"), "message size unbounded"),
        (
            lambda c: c["access_control"].update(
                policies=[
                    {**p, "rules": [r for r in p["rules"] if r != "learn-listeners"]}
                    for p in c["access_control"]["policies"]
                ]
            ),
            "never hear of a subscriber",
        ),
    ],
)
def test_lint_refuses_each_insecure_setting(change, needle: str, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    """Each insecure setting is refused with a message naming it."""
    assert _lint(SECURE, tmp_path) == []
    cfg = copy.deepcopy(SECURE)
    change(cfg)
    problems = _lint(cfg, tmp_path)
    assert any(needle in p for p in problems), problems


def test_deploy_check_command_exit_codes(tmp_path: Path) -> None:
    """`bite deploy check` exits 2 listing problems, 0 on the shipped config."""
    from typer.testing import CliRunner

    from bite_cli.main import app

    bad = copy.deepcopy(SECURE)
    bad["scouting"]["multicast"]["enabled"] = True
    path = tmp_path / "bad.json5"
    path.write_text(json.dumps(bad))
    runner = CliRunner()
    result = runner.invoke(app, ["deploy", "check", str(path)])
    assert result.exit_code == 2 and "multicast" in result.output
    ok = runner.invoke(app, ["deploy", "check", str(ROOT / "deployments" / "lab" / "router.json5")])
    assert ok.exit_code == 0, ok.output


# -- compose and Dockerfile (checked without a Docker engine) ----------------------------------------

COMPOSE = ROOT / "deployments" / "compose" / "docker-compose.yml"
DOCKERFILE = ROOT / "deployments" / "Dockerfile"
COMPOSE_KEYS = {"services", "networks", "volumes", "configs", "secrets", "include"}
SERVICE_KEYS = {
    "image", "build", "command", "entrypoint", "environment", "depends_on", "healthcheck", "restart",
    "ports", "volumes", "networks", "user", "working_dir", "env_file", "labels", "expose", "pull_policy",
}  # fmt: skip


def test_compose_file_is_well_formed_and_current() -> None:
    """The compose file has the spec's shape, is what the generator writes, and pins the zenoh image."""
    from bite.deploy import compose

    data = yaml.safe_load(COMPOSE.read_text())
    assert set(data) <= COMPOSE_KEYS
    assert data == compose(TEAM, "/app/examples/formation/formation.yaml")
    services = data["services"]
    for name, svc in services.items():
        assert set(svc) <= SERVICE_KEYS, (name, set(svc) - SERVICE_KEYS)
        assert "image" in svc or "build" in svc
        assert all(isinstance(a, str) for a in svc.get("command", []))
        for dep in svc.get("depends_on", {}):
            assert dep in services
    assert services["zenohd"]["image"] == f"eclipse/zenoh:{ZENOH_VERSION}"
    assert {n for n in services if n.startswith("agent-")} == {f"agent-{r}" for r in TEAM.robots}


def test_compose_file_runs_on_compose_v1_and_builds_the_image_once() -> None:
    """No top-level key Compose v1 (1.29) rejects; one service builds bite:latest, the others never pull it."""
    data = yaml.safe_load(COMPOSE.read_text())
    assert set(data) == {"services"}  # v1 refuses `name:`; `version:` is obsolete in v2
    services = data["services"]
    builders = [n for n, svc in services.items() if "build" in svc]
    assert builders == ["aibo-sim"]
    for name, svc in services.items():
        if svc["image"] == "bite:latest" and name not in builders:
            assert svc["pull_policy"] == "never", name
            assert svc["depends_on"]["aibo-sim"]["condition"] == "service_healthy"


def test_compose_simulator_health_check_probes_no_port_an_agent_holds() -> None:
    """The simulator is probed on its robots' console ports, which no agent connects to."""
    import ast

    from bite.robots.aibo import PORTS

    sim = yaml.safe_load(COMPOSE.read_text())["services"]["aibo-sim"]
    test = sim["healthcheck"]["test"]
    assert test[:3] == ["CMD", "python", "-c"]
    probed = ast.literal_eval(test[3].split(" for p in ")[1].removesuffix("]"))
    stride = int(sim["command"][sim["command"].index("--port-stride") + 1])
    assert probed == [PORTS.console + i * stride for i in range(len(TEAM.robots))]
    held = {PORTS.controller, PORTS.walk, PORTS.head, PORTS.estop, PORTS.worldstate, PORTS.pids, PORTS.perception}
    agent_ports = {p + i * stride for p in held for i in range(len(TEAM.robots))}
    assert not set(probed) & agent_ports


def test_compose_agent_commands_parse_as_bite_agent_arguments() -> None:
    """Every agent service's command is a valid bite-agent command line (parsed, not run)."""
    command = typer.main.get_command(agent_app)
    for name, svc in yaml.safe_load(COMPOSE.read_text())["services"].items():
        if name.startswith("agent-"):
            ctx = command.make_context("bite-agent", list(svc["command"]))
            assert ctx.params["robot"] == name.removeprefix("agent-")
            assert ctx.params["driver"] == "aibo"


def test_dockerfile_structure() -> None:
    """The Dockerfile starts FROM, runs as a non-root user, has a health check, and its entrypoint is bite-agent."""
    lines = [ln.strip() for ln in DOCKERFILE.read_text().replace("\\\n", " ").splitlines()]
    steps = [ln for ln in lines if ln and not ln.startswith("#")]
    assert steps[0].startswith("FROM ")
    final = steps[max(i for i, s in enumerate(steps) if s.startswith("FROM ")) :]
    users = [s.split()[1] for s in final if s.startswith("USER ")]
    assert users and users[-1] not in ("root", "0")
    assert any(s.startswith("HEALTHCHECK ") for s in final)
    entry = [s for s in final if s.startswith("ENTRYPOINT ")]
    assert entry and json.loads(entry[-1].removeprefix("ENTRYPOINT ")) == ["bite-agent"]
    scripts = (ROOT / "pyproject.toml").read_text()
    assert 'bite-agent = "bite_cli.agent:main"' in scripts
    known = {
        "FROM",
        "RUN",
        "COPY",
        "WORKDIR",
        "USER",
        "HEALTHCHECK",
        "ENTRYPOINT",
        "CMD",
        "ENV",
        "ARG",
        "EXPOSE",
        "LABEL",
    }
    assert all(shlex.split(s)[0] in known for s in steps)


def test_dockerfile_final_stage_copies_an_installed_environment_not_wheels() -> None:
    """The final stage copies the build stage's virtual environment; no wheel or pip install happens there."""
    steps = [ln.strip() for ln in DOCKERFILE.read_text().replace("\\\n", " ").splitlines()]
    steps = [s for s in steps if s and not s.startswith("#")]
    final = steps[max(i for i, s in enumerate(steps) if s.startswith("FROM ")) :]
    assert "COPY --from=build /opt/bite /opt/bite" in final
    assert not [s for s in final if "whl" in s or "pip " in s]
