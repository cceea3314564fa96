"""Shared fixtures: paths, a spec writer, and a real Zenoh router on a free loopback port."""

from __future__ import annotations

import sys
from collections.abc import AsyncIterator, Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

ROOT = Path(__file__).resolve().parent.parent
FORMATION = ROOT / "examples" / "formation" / "formation.yaml"
sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(ROOT))  # bench/ helpers, however pytest is started


@pytest.fixture
def write_spec(tmp_path: Path) -> Callable[[str], Path]:
    """Write a YAML spec into a temp folder and return its path."""

    def write(text: str, name: str = "spec.yaml") -> Path:
        p = tmp_path / name
        p.write_text(text)
        return p

    return write


@pytest.fixture(autouse=True)
def _fresh_logging() -> Iterator[None]:
    """Each test starts with structlog's defaults, whatever an in-process CLI call configured."""
    from bite.logs import reset_logging

    yield
    reset_logging()


@pytest.fixture
async def router() -> AsyncIterator[tuple[str, ...]]:
    """An embedded Zenoh router on a free loopback port; yields its endpoints."""
    from bite.bus import Router

    async with Router() as r:
        yield r.endpoints


def pytest_sessionfinish(session: pytest.Session, exitstatus: int) -> None:
    """Every zenoh session a test opened through bite must be closed by the end of the run."""
    from bite.bus.session import live_sessions

    left = live_sessions()
    if left:
        session.exitstatus = 1
        print(f"\n{left} zenoh session(s) opened through bite were never closed")


def raw_session(endpoints: tuple[str, ...]) -> Any:
    """A bare zenoh client session of a router (multicast off): a stranger, no bite bus."""
    import json

    import zenoh

    cfg = zenoh.Config()
    cfg.insert_json5("mode", '"client"')
    cfg.insert_json5("connect/endpoints", json.dumps(list(endpoints)))
    cfg.insert_json5("scouting/multicast/enabled", "false")
    return zenoh.open(cfg)
