"""Several routers: `bite router --connect`, the mesh configs of `bite deploy mesh-config`, the lab
ACL across three sites, and one team spread over three router processes."""

from __future__ import annotations

import asyncio
import contextlib
import json
import subprocess
import sys
from collections.abc import AsyncIterator, Iterator
from pathlib import Path

import pytest
import zenoh
from typer.testing import CliRunner

from bite.bus import Router, free_port
from bite.bus.lint import lint_config
from bite.chaos.procs import RouterProcess
from bite.deploy import Site, client_config, make_certs, mesh_configs
from bite.spec import load_team
from bite_cli.main import app

from conftest import FORMATION, ROOT, raw_session
from test_deploy import Raw, _flatten, arrives

pytest.importorskip("cryptography")
TEAM = load_team(FORMATION)
M = TEAM.spec.mission
SITES = ("hall", "lab2", "yard")
SHIPPED = ROOT / "deployments" / "mesh"


@pytest.fixture(scope="module")
def pki(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A lab CA with a router certificate per site, the robots, an operator and an intruder."""
    root = tmp_path_factory.mktemp("mesh-pki")
    make_certs(root / "lab", [*TEAM.robots, "intruder"], routers=SITES)
    return root


def write_mesh(pki: Path, folder: Path) -> dict[str, int]:
    """The mesh configs for the three sites on free loopback ports (a at hall, b at lab2, c at yard)."""
    ports = {s: free_port() for s in SITES}
    sites = [Site(s, f"tls/localhost:{ports[s]}") for s in SITES]
    for site, files in mesh_configs(TEAM, str(pki / "lab"), sites, bind="127.0.0.1").items():
        (folder / site).mkdir(parents=True, exist_ok=True)
        (folder / site / "router.json5").write_text(json.dumps(files["router"]))
        for robot, cfg in files["agents"].items():
            (folder / site / f"agent-{robot}.json5").write_text(json.dumps(cfg))
    return ports


@pytest.fixture
def raw(pki: Path) -> Iterator[Raw]:
    r = Raw(pki)
    try:
        yield r
    finally:
        r.close()


def test_a_router_started_with_connect_links_to_another() -> None:
    """`bite router --connect` (a separate process) links to a router: a client of each hears the other."""
    p1, p2 = free_port(), free_port()
    cmd = [sys.executable, "-P", "-m", "bite_cli.main", "router"]
    first = subprocess.Popen([*cmd, "--listen", f"tcp/127.0.0.1:{p1}"], stdout=subprocess.PIPE)
    second = subprocess.Popen(
        [*cmd, "--listen", f"tcp/127.0.0.1:{p2}", "--connect", f"tcp/127.0.0.1:{p1}"], stdout=subprocess.PIPE
    )
    try:
        assert first.stdout is not None and second.stdout is not None
        first.stdout.readline()
        assert f"linked to tcp/127.0.0.1:{p1}" in second.stdout.readline().decode()
        a, b = raw_session((f"tcp/127.0.0.1:{p1}",)), raw_session((f"tcp/127.0.0.1:{p2}",))
        got: list[str] = []
        sub = b.declare_subscriber("bite/m/**", lambda s: got.append(str(s.key_expr)))
        try:
            arrives(got, "bite/m/team/team/x/s/a", a.put, within=15)
        finally:
            sub.undeclare()
            a.close()
            b.close()
    finally:
        for p in (second, first):
            p.terminate()
            p.wait(10)
            if p.stdout is not None:
                p.stdout.close()
    assert (first.returncode, second.returncode) == (0, 0)  # SIGTERM: a service manager's stop


def test_mesh_configs_pass_the_lint_and_link_every_pair_of_sites_once(pki: Path, tmp_path: Path) -> None:
    """Each site's router is a lab config naming the others as trunks; site i connects to the sites
    before it; robots go round-robin unless placed."""
    sites = [Site(s, f"tls/{s}.lab.local:7447") for s in SITES]
    out = mesh_configs(TEAM, "certs", sites, {"c": "hall"})
    assert {s: sorted(out[s]["agents"]) for s in SITES} == {"hall": ["a", "c"], "lab2": ["b"], "yard": []}
    links = {s: out[s]["router"]["connect"]["endpoints"] for s in SITES}
    assert links == {"hall": [], "lab2": ["tls/hall.lab.local:7447"], "yard": [e.endpoint for e in sites[:2]]}
    for s in SITES:
        path = tmp_path / f"{s}.json5"
        path.write_text(json.dumps(out[s]["router"]))
        assert lint_config(str(path)) == []
        trunk = next(x for x in out[s]["router"]["access_control"]["subjects"] if x["id"] == "routers")
        assert sorted(trunk["cert_common_names"]) == sorted(set(SITES) - {s})
    with pytest.raises(ValueError, match="is not tls/HOST:PORT"):
        mesh_configs(TEAM, "certs", [Site("hall", "tcp/h:1"), Site("lab2", "tls/l:1")])


def test_the_shipped_mesh_is_what_the_generator_writes() -> None:
    """deployments/mesh/ holds `bite deploy mesh-config` output for its README's three sites."""
    sites = [Site(s, f"tls/{s}.lab.local:7447") for s in SITES]
    for site, files in mesh_configs(TEAM, "deployments/mesh/certs", sites).items():
        assert json.loads((SHIPPED / site / "router.json5").read_text()) == files["router"]
        for robot, cfg in files["agents"].items():
            assert json.loads((SHIPPED / site / f"agent-{robot}.json5").read_text()) == cfg
        assert lint_config(str(SHIPPED / site / "router.json5")) == []


def test_mesh_config_command_writes_a_folder_per_site_and_refuses_bad_sites(tmp_path: Path) -> None:
    """`bite deploy mesh-config` writes each site's router and robots; a bad site list exits 2."""
    runner = CliRunner()
    sites = ",".join(f"{s}=tls/{s}.lab.local:7447" for s in SITES)
    ok = runner.invoke(app, ["deploy", "mesh-config", str(FORMATION), "--sites", sites, "--out", str(tmp_path)])
    assert ok.exit_code == 0, ok.output
    assert sorted(p.name for p in (tmp_path / "hall").iterdir()) == ["agent-a.json5", "operator.json5", "router.json5"]
    bad = runner.invoke(app, ["deploy", "mesh-config", str(FORMATION), "--sites", "hall=tls/h:1", "--place", "z=hall"])
    assert bad.exit_code == 2
    assert "at least two sites" in bad.output and "'z' is not in the spec" in bad.output


@contextlib.contextmanager
def secured_mesh(pki: Path, folder: Path) -> Iterator[dict[str, str]]:
    """The three secured routers in this process; yields each site's client endpoint."""
    ports = write_mesh(pki, folder)
    with contextlib.ExitStack() as stack:
        for s in SITES:
            stack.enter_context(Router(config_file=str(folder / s / "router.json5")))
        yield {s: f"tls/localhost:{ports[s]}" for s in SITES}


def test_the_lab_acl_holds_across_three_meshed_sites(pki: Path, tmp_path: Path, raw: Raw) -> None:
    """Across the mesh a robot hears the others; a forgery stops at its own site; an inbox reaches its
    robot alone (not a robot of the sender's site listening to everything); an intruder hears nothing."""
    with secured_mesh(pki, tmp_path) as at:
        a, b, c = raw.client(at["hall"], "a"), raw.client(at["lab2"], "b"), raw.client(at["yard"], "c")
        intruder = raw.client(at["yard"], "intruder")
        got_a, got_b = raw.heard(a, f"bite/{M}/team/**"), raw.heard(b, f"bite/{M}/team/**")
        got_intruder = raw.heard(intruder, f"bite/{M}/team/**")
        arrives(got_a, f"bite/{M}/team/team/x/s/c", c.put, within=15)  # yard -> hall
        arrives(got_b, f"bite/{M}/team/team/x/s/c", c.put, within=15)  # yard -> lab2
        ballot = f"bite/{M}/team/team/to/a/x~decide~1/s1.ballot/c"
        arrives(got_a, ballot, c.put)  # c's ballot to a's inbox crosses two routers...
        c.put(f"bite/{M}/team/team/y/s/b", b"forged")  # c speaking for b: denied at yard
        intruder.put(f"bite/{M}/team/team/y/s/intruder", b"noise")
        marker = f"bite/{M}/team/team/z/s/c"
        arrives(got_b, marker, c.put)
        arrives(got_a, marker)
        assert ballot not in got_b  # ...and reaches a alone
        assert f"bite/{M}/team/team/y/s/b" not in got_a + got_b
        assert f"bite/{M}/team/team/y/s/intruder" not in got_a + got_b
        assert [k for k in got_intruder if not k.endswith("/intruder")] == []  # its own put is local delivery


def test_a_stranger_linking_as_a_router_is_denied_like_a_client(pki: Path, tmp_path: Path, raw: Raw) -> None:
    """A session in router mode holding a lab certificate no site names (not a trunk) links to a
    site's router but hears nothing of the team and forges nothing into it."""
    with secured_mesh(pki, tmp_path) as at:
        a, b = raw.client(at["hall"], "a"), raw.client(at["lab2"], "b")
        cfg = client_config("intruder", str(pki / "lab"), [at["hall"]])
        cfg["mode"] = "router"
        cfg["listen"] = {"endpoints": []}
        z = zenoh.Config()
        for key, value in _flatten(cfg).items():
            z.insert_json5(key, json.dumps(value))
        rogue = zenoh.open(z)
        raw.sessions.append(rogue)
        got_rogue, got_b = raw.heard(rogue, f"bite/{M}/team/**"), raw.heard(b, f"bite/{M}/team/**")
        assert len(rogue.info.routers_zid()) >= 1  # it is linked
        rogue.put(f"bite/{M}/team/team/x/s/b", b"forged")
        arrives(got_b, f"bite/{M}/team/team/x/s/a", a.put, within=15)  # a's reach b across the mesh...
        assert f"bite/{M}/team/team/x/s/b" not in got_b  # ...the rogue router's forgery does not
        assert not [k for k in got_rogue if k.endswith("/a")]  # and it heard none of a's


@pytest.fixture
async def mesh_processes(pki: Path, tmp_path: Path) -> AsyncIterator[Path]:
    """The three secured routers, each a `bite router --config` process of its own."""
    ports = write_mesh(pki, tmp_path)
    routers = [
        RouterProcess(ports[s], tmp_path / f"{s}.log", tmp_path / s / "router.json5") for s in SITES
    ]  # fmt: skip
    try:
        for r in routers:
            await r.start()
        yield tmp_path
    finally:
        for r in routers:
            await r.kill()


@pytest.mark.slow
async def test_one_team_spread_over_three_router_processes_completes(mesh_processes: Path) -> None:
    """The formation mission completes with a, b and c (three `bite-agent` processes) at three sites
    whose routers (three `bite router --config` processes, mutual TLS, the lab ACL) are meshed:
    every decision crosses the mesh, and all commit the same results."""
    where = {"a": "hall", "b": "lab2", "c": "yard"}
    procs = {}
    try:
        for r in TEAM.robots:
            config = mesh_processes / where[r] / f"agent-{r}.json5"
            cmd = [sys.executable, "-P", "-m", "bite_cli.agent", "--spec", str(FORMATION), "--robot", r]
            cmd += ["--zenoh-config", str(config), "--speed", "20", "--report", str(mesh_processes / f"{r}.json")]
            procs[r] = await asyncio.create_subprocess_exec(*cmd, "--log-level", "warning")
        async with asyncio.timeout(90):
            codes = {r: await p.wait() for r, p in procs.items()}
    finally:
        for p in procs.values():
            if p.returncode is None:
                p.kill()
                await p.wait()
    assert codes == {"a": 0, "b": 0, "c": 0}
    reports = [json.loads((mesh_processes / f"{r}.json").read_text()) for r in TEAM.robots]
    assert [r["status"] for r in reports] == ["done"] * 3
    commits = [r["stats"]["commits"] for r in reports]
    assert commits[0] and commits[0] == commits[1] == commits[2]  # one team: the same results everywhere
    assert all(r["stats"]["received"] > 0 for r in reports)
