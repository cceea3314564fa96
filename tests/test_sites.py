"""bite chaos's site-cut fault: a team over a mesh of site routers, one site cut off from the others."""

from __future__ import annotations

import asyncio
import json
import subprocess
import sys
from pathlib import Path

import pytest

from bite.chaos import FAULTS, plan
from bite.chaos.sites import SiteMesh, site_of

from conftest import FORMATION, ROOT


def test_a_site_cut_plan_takes_one_site_but_the_operators_and_replays_from_its_seed() -> None:
    """site-cut targets every robot of one site other than site 0 (round-robin placement), for
    0.5-3 x lease, the same for the same seed."""
    robots = [f"r{i}" for i in range(6)]
    assert "site-cut" in FAULTS
    for seed in range(8):
        p = plan("site-cut", seed, robots, 2.0)
        assert p == plan("site-cut", seed, robots, 2.0)
        site = int(p.detail["site"].removeprefix("site"))
        assert site in (1, 2) and p.targets == tuple(r for r in robots if site_of(robots, r) == site)
        assert len(p.targets) == 2 and 1.0 <= p.duration <= 6.0


async def test_a_mesh_links_every_pair_of_sites_once_and_places_robots_round_robin(tmp_path: Path) -> None:
    """Site j's router connects through a proxy to each site before it (bytes sent into the proxy
    reach site i's port; a cut holds them); robot i is at site i mod 3."""
    robots = [f"r{i}" for i in range(6)]
    mesh = SiteMesh(robots, tmp_path)
    heard: dict[int, asyncio.Queue[bytes]] = {i: asyncio.Queue() for i in range(3)}

    def router_at(i: int):  # type: ignore[no-untyped-def]
        async def serve(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
            heard[i].put_nowait(await reader.readexactly(4))
            writer.close()

        return serve

    servers = [await asyncio.start_server(router_at(i), "127.0.0.1", port) for i, port in enumerate(mesh.ports)]
    try:
        async with asyncio.timeout(10), asyncio.TaskGroup() as tg:
            tasks = mesh.serve(tg)
            assert sorted(mesh.links) == [(0, 1), (0, 2), (1, 2)]
            ends = {k: p.endpoint for k, p in mesh.links.items()}
            assert [r.connect for r in mesh.routers] == [(), (ends[(0, 1)],), (ends[(0, 2)], ends[(1, 2)])]
            for (i, _), proxy in mesh.links.items():
                _, w = await asyncio.open_connection("127.0.0.1", proxy.port)
                w.write(b"ping")
                assert await heard[i].get() == b"ping"
                w.close()
            mesh.cut(2, True)  # site 2's links hold what they get; site 0 - site 1 still relays
            _, held = await asyncio.open_connection("127.0.0.1", mesh.links[(1, 2)].port)
            held.write(b"held")
            _, w = await asyncio.open_connection("127.0.0.1", mesh.links[(0, 1)].port)
            w.write(b"mark")
            assert await heard[0].get() == b"mark" and heard[1].empty()
            mesh.cut(2, False)
            assert await heard[1].get() == b"held"
            for writer in (held, w):
                writer.close()
            for t in tasks:
                t.cancel()
    finally:
        for srv in servers:
            srv.close()
    assert mesh.upstream("r4")[1] == mesh.routers[1].port and mesh.upstream("r3")[1] == mesh.routers[0].port


def test_lab_mode_refuses_an_explicit_site_cut(tmp_path: Path) -> None:
    """`bite chaos --lab --faults site-cut` exits 2: the site routers are plain."""
    cmd = [sys.executable, "-m", "bite_cli.main", "chaos", str(FORMATION), "--lab", "--faults", "site-cut"]
    proc = subprocess.run([*cmd, "--out", str(tmp_path)], capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert proc.returncode == 2 and "not with --lab" in proc.stderr


@pytest.mark.slow
def test_a_cut_site_leaves_the_others_view_and_only_it(tmp_path: Path) -> None:
    """`bite chaos --faults site-cut`: three site routers; while site 2 is cut off its robot leaves the
    operator's view (site 0); the others leave only once, when they exit; the run is checked and
    reported."""
    out = tmp_path / "chaos"
    cmd = [sys.executable, "-m", "bite_cli.main", "chaos", str(FORMATION), "--faults", "site-cut", "--seed", "0"]
    proc = subprocess.run(
        [*cmd, "--runs", "1", "--out", str(out), "--cap", "40"], capture_output=True, text=True, timeout=110, cwd=ROOT
    )
    assert proc.returncode in (0, 1), proc.stderr  # 1: it found violations (findings, not errors)
    assert any(line.split()[:2] == ["site-cut", "agreement"] for line in proc.stdout.splitlines()), proc.stdout
    folder = out / "site-cut-0"
    assert sorted(p.name for p in folder.glob("site*.log")) == ["site0.log", "site1.log", "site2.log"]
    h = json.loads((folder / "history.json").read_text())
    notes = {n["event"]: n for n in h["notes"]}
    cut, healed = notes["site_cut"]["t"], notes["site_healed"]["t"]
    assert notes["site_cut"]["detail"]["site"] == "site2"  # seed 0 cuts c's site (see the plan test)
    seen = {r: [(e["kind"], e["t"]) for e in h["liveness"] if e["robot"] == r] for r in "abc"}
    assert [k for k, _ in seen["a"]] == [k for k, _ in seen["b"]] == ["joined", "left"]  # left once: at its exit
    c_left = [t for k, t in seen["c"] if k == "left"]
    assert c_left and cut <= c_left[0] <= healed  # c went out of the others' view while its site was cut
    assert h["decisions"]
