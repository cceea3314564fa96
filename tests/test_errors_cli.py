"""What a new user trips on when starting things: exit codes and messages, through real processes on loopback."""

from __future__ import annotations

import json
import os
import queue
import re
import signal
import socket
import subprocess
import sys
import threading
from collections.abc import Iterator
from pathlib import Path

import pytest
import structlog

from bite.bus import Bus, BusConfig, Router, free_port, open_session
from bite.bus.diagnose import clean
from bite.errors import BusSetupError, PeerLostError, RouterUnreachable
from bite.spec import load_team

from conftest import FORMATION, ROOT

TEAM = load_team(FORMATION)
RUST_PATH = ".rs:"


def bite(*args: str, cli: str = "main", timeout: float = 90) -> subprocess.CompletedProcess[str]:
    """Run ``bite`` (or ``bite-agent`` with cli="agent") as a real process; bounded in time."""
    return subprocess.run(
        [sys.executable, "-m", f"bite_cli.{cli}", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )


def said(result: subprocess.CompletedProcess[str]) -> str:
    """The process's stderr as one line, without the box drawing of click's error panel."""
    return " ".join(re.sub("[│╭╮╰╯─]", " ", result.stderr).split())


def agent(*args: str) -> subprocess.CompletedProcess[str]:
    """Run robot a's ``bite-agent`` of the formation spec with ``args``."""
    return bite("--spec", str(FORMATION), "--robot", "a", *args, cli="agent")


@pytest.fixture
def busy_port() -> Iterator[int]:
    """A loopback port some other program listens on."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        yield int(s.getsockname()[1])


def test_a_malformed_endpoint_exits_2_naming_it_under_router_run_and_agent() -> None:
    """`--listen garbage` (router, run) and `--connect garbage` (agent): exit 2, the form expected, no Json5Err."""
    for result in (
        bite("router", "--listen", "garbage"),
        bite("run", str(FORMATION), "--listen", "garbage"),
        agent("--connect", "garbage"),
    ):
        assert result.returncode == 2, result.stderr
        assert "endpoint 'garbage' is not of the form PROTOCOL/HOST:PORT" in result.stderr
        assert "Json5Err" not in result.stderr and RUST_PATH not in result.stderr


def test_a_busy_port_exits_2_under_both_router_and_run(busy_port: int) -> None:
    """A port another program holds is bad input for `bite router` and `bite run` alike: exit 2, 'in use'."""
    endpoint = f"tcp/127.0.0.1:{busy_port}"
    for result in (bite("router", "--listen", endpoint), bite("run", str(FORMATION), "--listen", endpoint)):
        assert result.returncode == 2, result.stderr
        assert f"cannot listen on {endpoint}: the port is in use" in result.stderr
        assert RUST_PATH not in result.stderr


def test_an_unknown_log_level_is_refused_with_exit_2() -> None:
    """`--log-level loud` is bad input for `bite run` and `bite-agent`, naming the levels there are."""
    for result in (bite("run", str(FORMATION), "--log-level", "loud"), agent("--log-level", "loud")):
        assert result.returncode == 2, result.stderr
        assert "'loud' is not a log level; use one of debug, info, warning, error" in said(result)


def test_agent_options_of_another_driver_are_refused_not_ignored() -> None:
    """AIBO options under the kinematic driver, or an unknown driver: exit 2 at once, naming the
    flags (not a 30 s wait for a router and exit 1)."""
    result = agent("--perception", "foo", "--aibo-model", "ERS-210")
    assert result.returncode == 2, result.stderr
    assert "--aibo-model, --perception apply only with --driver aibo (the driver is kinematic)" in said(result)
    result = agent("--driver", "foo")
    assert result.returncode == 2 and "--driver ($.driver.kind)" in said(result), result.stderr


def test_a_missing_tls_ca_file_is_named_at_once(tmp_path: Path) -> None:
    """`--tls-ca` pointing at no file: exit 2 before any connection attempt, naming the file and how to make it."""
    ca = tmp_path / "certs" / "ca.pem"
    result = agent("--connect", "tls/127.0.0.1:7447", "--tls-ca", str(ca))
    assert result.returncode == 2, result.stderr
    assert f"the CA certificate {ca}" in result.stderr and "do not exist" in result.stderr
    assert f"bite deploy certs SPEC --out {ca.parent}" in result.stderr
    assert "router_unreachable_retrying" not in result.stderr


def test_missing_certificates_given_relative_and_absolute_are_named_not_a_crash() -> None:
    """A relative CA beside an absolute certificate (os.path.commonpath refuses to mix them): the
    same "do not exist" refusal, exit 2, not a ValueError traceback."""
    tls = ["--tls-ca", "nowhere/ca.pem", "--tls-cert", "/nowhere/a.pem", "--tls-key", "nowhere/a.key"]
    result = agent("--connect", "tls/127.0.0.1:7447", *tls)
    assert result.returncode == 2, result.stderr
    assert "do not exist" in result.stderr and "Traceback" not in result.stderr


def test_a_router_whose_certificates_are_missing_names_each_file(tmp_path: Path) -> None:
    """The lab router config before `bite deploy certs`: exit 2 naming the config, every missing file and the fix."""
    from bite.deploy import router_config

    config = tmp_path / "router.json5"
    certs = tmp_path / "certs"
    config.write_text(json.dumps(router_config(TEAM, str(certs), [f"tls/127.0.0.1:{free_port()}"])))
    result = bite("router", "--config", str(config))
    assert result.returncode == 2, result.stderr
    assert f"files named in {config} do not exist" in result.stderr
    for name in ("ca.pem", "router.pem", "router.key"):
        assert str(certs / name) in result.stderr
    assert "Invalid TLS private key file" not in result.stderr and RUST_PATH not in result.stderr


async def test_no_router_says_nothing_listens_once_then_gives_up() -> None:
    """No router: one warning that nothing listens at the endpoint (not one per retry), then RouterUnreachable."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with structlog.testing.capture_logs() as logs, pytest.raises(RouterUnreachable) as caught:
        await Bus("m", "a", BusConfig(connect=(endpoint,))).start(connect_within=2.0)
    message = str(caught.value)
    assert f"{endpoint}: nothing listens on 127.0.0.1:" in message and "is the router running" in message
    assert RUST_PATH not in message and "Unable to connect" not in message
    retries = [e for e in logs if e["event"] == "router_unreachable_retrying"]
    assert len(retries) > 1  # it did retry...
    assert [e["log_level"] for e in retries].count("warning") == 1  # ...and said so once


@pytest.fixture(scope="module")
def tls_router(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[int, Path]]:
    """A lab router (mutual TLS) on a free loopback port; yields its port and the certificates' folder."""
    pytest.importorskip("cryptography")
    from bite.deploy import make_certs, router_config

    root = tmp_path_factory.mktemp("lab")
    make_certs(root / "certs", TEAM.robots)
    port = free_port()
    config = root / "router.json5"
    config.write_text(json.dumps(router_config(TEAM, str(root / "certs"), [f"tls/127.0.0.1:{port}"])))
    with Router(config_file=str(config)):
        yield port, root / "certs"


def test_a_plain_tcp_agent_against_a_tls_router_is_told_to_use_tls(tls_router: tuple[int, Path]) -> None:
    """bite-agent over tcp/ to a TLS router fails without retrying, saying the port answers and to use tls/."""
    port, _ = tls_router
    result = agent("--connect", f"tcp/127.0.0.1:{port}", "--log-level", "warning")
    assert result.returncode == 1, result.stderr
    assert f"127.0.0.1:{port} accepts TCP connections but no zenoh session opened over plain TCP" in result.stderr
    assert f"connect with tls/127.0.0.1:{port} and --tls-ca" in result.stderr
    assert "router_unreachable_retrying" not in result.stderr and RUST_PATH not in result.stderr


def test_a_tls_client_the_router_refuses_gets_what_to_check(tls_router: tuple[int, Path]) -> None:
    """A TLS client without its certificate: PeerLostError (not retried) naming the CA, the host and mutual TLS."""
    port, certs = tls_router
    cfg = BusConfig(connect=(f"tls/localhost:{port}",), extra=BusConfig.tls(str(certs / "ca.pem")))
    with pytest.raises(PeerLostError) as caught:
        open_session(cfg)
    assert not isinstance(caught.value, RouterUnreachable)
    message = str(caught.value)
    assert f"the router at localhost:{port} answers but the TLS session failed" in message
    assert "--tls-cert, --tls-key" in message and RUST_PATH not in message


def test_another_robots_certificate_is_refused_before_joining(tls_router: tuple[int, Path]) -> None:
    """Robot a with robot b's certificate would be taken for b by the router (and a would never
    appear): exit 2 at once, naming whose certificate it is, not a join timeout blaming b and c."""
    port, certs = tls_router
    tls = ["--tls-ca", str(certs / "ca.pem"), "--tls-cert", str(certs / "b.pem"), "--tls-key", str(certs / "b.key")]
    result = agent("--connect", f"tls/127.0.0.1:{port}", *tls)
    assert result.returncode == 2, result.stderr
    assert f"the certificate {certs / 'b.pem'} belongs to robot b, not a" in said(result)
    from bite.deploy import client_config

    config = certs.parent / "agent-b.json5"  # b's own lab config, given to robot a
    config.write_text(json.dumps(client_config("b", str(certs), [f"tls/127.0.0.1:{port}"])))
    result = agent("--zenoh-config", str(config))
    assert result.returncode == 2, result.stderr
    assert "belongs to robot b, not a" in said(result)


def test_certificates_without_cryptography_say_how_to_install_it(monkeypatch: pytest.MonkeyPatch) -> None:
    """`bite deploy certs` without the cryptography package: exit 2 and the install command for a clone."""
    from typer.testing import CliRunner

    from bite_cli.main import app

    monkeypatch.setitem(sys.modules, "cryptography", None)  # `import cryptography` now raises ImportError
    result = CliRunner().invoke(app, ["deploy", "certs", str(FORMATION), "--out", "unused"])
    assert result.exit_code == 2
    assert "pip install -e '.[lab]'" in result.output


def test_zenoh_messages_lose_rust_paths_and_json5_wrappers(tmp_path: Path) -> None:
    """clean() on zenoh's real texts: no source paths, no Json5Err(...), the line and column kept."""
    raw = (
        'Json5Err(Message { msg: "Endpoints must be of the form <protocol>/<address>: garbage at '
        '/root/.cargo/git/checkouts/zenoh-9c599d5ef3e0480e/cc83980/commons/zenoh-protocol/src/core/endpoint.rs:615.", '
        "location: Some(Location { line: 1, column: 1 }) }) at "
        "/root/.cargo/git/checkouts/zenoh-9c599d5ef3e0480e/cc83980/zenoh/src/api/config.rs:86."
    )
    assert clean(raw) == "Endpoints must be of the form <protocol>/<address>: garbage (line 1, column 1)"
    config = tmp_path / "bad.json5"
    config.write_text('{mode: "router", bogus: 1}')
    with pytest.raises(BusSetupError, match=r"unknown field `bogus`.*\(line 1, column \d+\)"):
        open_session(BusConfig(mode="router", config_file=str(config)))


def readme_recipe(port: int) -> str:
    """The README's first "started by hand" recipe, on ``port`` instead of 7447, with this venv's commands."""
    text = (ROOT / "README.md").read_text()
    section = text[text.index("### A team started by hand") :]
    block = section[section.index("```sh\n") + 6 : section.index("\n```", section.index("```sh\n"))]
    assert block.startswith("(") and "wait $a" in block  # the recipe this test is about
    return block.replace("7447", str(port))


def start_recipe(script: Path) -> tuple[subprocess.Popen[str], queue.Queue[str]]:
    """Run a shell recipe as a terminal would (own process group, SIGINT not ignored); its output lines queue up."""
    bindir = str(Path(sys.executable).parent)
    proc = subprocess.Popen(
        ["bash", str(script)],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        start_new_session=True,
        env={**os.environ, "PATH": f"{bindir}:{os.environ['PATH']}", "PYTHONUNBUFFERED": "1"},
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    lines: queue.Queue[str] = queue.Queue()
    assert proc.stdout is not None
    out = proc.stdout

    def read() -> None:
        try:
            for line in out:
                lines.put(line)
        except ValueError:  # the pipe was closed by stop()
            pass

    threading.Thread(target=read, daemon=True).start()
    return proc, lines


def stop(proc: subprocess.Popen[str]) -> None:
    """Stop a recipe still running (a failed test) and close its pipe."""
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGTERM)
        proc.wait(timeout=30)
    assert proc.stdout is not None
    proc.stdout.close()


def group_left(pgid: int) -> list[str]:
    """The processes still in process group ``pgid``."""
    ps = subprocess.run(["ps", "-o", "pid=,args=", "-g", str(pgid)], capture_output=True, text=True, timeout=10)
    return [ln for ln in ps.stdout.splitlines() if ln.strip()]


def test_the_by_hand_recipe_stops_router_and_agents_on_ctrl_c(tmp_path: Path) -> None:
    """README recipe: Ctrl-C once all three agents run ends it with 130 and leaves no agent or router behind."""
    script = tmp_path / "recipe.sh"
    script.write_text(readme_recipe(free_port()))
    proc, lines = start_recipe(script)
    try:
        said = ""  # the three processes' lines interleave on one pipe: count in the whole text
        while said.count('"event": "mission_started"') < 3:  # bounded: each get waits at most 60 s
            said += lines.get(timeout=60)
        os.killpg(proc.pid, signal.SIGINT)
        assert proc.wait(timeout=60) == 130
        assert group_left(proc.pid) == []
    finally:
        stop(proc)


@pytest.mark.slow
def test_the_by_hand_recipe_ends_with_the_mission(tmp_path: Path) -> None:
    """README recipe (agents at --speed 4): it returns 0 when the mission is done, and stops its router."""
    script = tmp_path / "recipe.sh"
    script.write_text(readme_recipe(free_port()).replace("--robot $r", "--robot $r --speed 4"))
    proc, _ = start_recipe(script)
    try:
        assert proc.wait(timeout=180) == 0
        assert group_left(proc.pid) == []
    finally:
        stop(proc)
