"""The harness's own processes: a ``bite router`` it can kill and restart, and reading agents' logs."""

from __future__ import annotations

import asyncio
import socket
import sys
from pathlib import Path

import msgspec

__all__ = ["RouterProcess", "rejections"]

READY_TRIES = 400  # router readiness probes, 50 ms apart (a loaded machine takes seconds to import)


class RouterProcess:
    """A ``bite router`` OS process on a fixed loopback port (killed and restarted at will).

    With ``config`` (a zenoh router config, e.g. the lab one listening with TLS on ``port``) the
    router runs that config; otherwise it listens on plain TCP. It links to the routers at
    ``connect`` (a mesh of sites: :mod:`.sites`).
    """

    def __init__(self, port: int, log: Path, config: Path | None = None, connect: tuple[str, ...] = ()) -> None:
        self.port = port
        self.config = config
        self.connect = connect
        self.endpoint = f"{'tls' if config else 'tcp'}/127.0.0.1:{port}"
        self.log = log
        self.proc: asyncio.subprocess.Process | None = None

    async def start(self) -> None:
        where = ["--config", str(self.config)] if self.config else ["--listen", self.endpoint]
        where += [a for e in self.connect for a in ("--connect", e)]
        cmd = [sys.executable, "-P", "-m", "bite_cli.main", "router", *where]  # -P: not the working folder's bite/
        with self.log.open("ab") as f:
            self.proc = await asyncio.create_subprocess_exec(*cmd, stdout=f, stderr=f, start_new_session=True)
        for _ in range(READY_TRIES):
            if await asyncio.to_thread(_port_open, self.port):
                return
            if self.proc.returncode is not None:
                break
            await asyncio.sleep(0.05)
        raise RuntimeError(f"the router on {self.endpoint} did not start (its log: {self.log})")

    async def kill(self) -> None:
        if self.proc is not None and self.proc.returncode is None:
            self.proc.kill()
            await self.proc.wait()
        self.proc = None


def rejections(log: str) -> dict[str, int]:
    """Messages an agent refused, by class, from the ``message_dropped`` events in its log (with
    the repeats the log's rate limit counted instead of logging: bite/logs.py)."""
    out: dict[str, int] = {}
    for line in log.splitlines():
        if '"message_dropped"' not in line:
            continue
        try:
            event = msgspec.json.decode(line)
        except msgspec.DecodeError:
            continue
        if not isinstance(event, dict):
            continue
        reason = str(event.get("reason", ""))
        if event.get("event") == "log_repeats_suppressed":
            n = int(event.get("count", 0))
        elif event.get("event") == "message_dropped":
            n = 1 + int(event.get("repeats_suppressed", 0))
        else:
            continue
        if "exceeds the cap" in reason:
            kind = "oversized"
        elif reason.startswith("malformed"):
            kind = "malformed"
        elif "does not match key" in reason or "own key" in reason:
            kind = "impersonation"
        else:
            kind = "other"
        out[kind] = out.get(kind, 0) + n
    return out


def _port_open(port: int) -> bool:
    with socket.socket() as s:
        s.settimeout(0.2)
        return s.connect_ex(("127.0.0.1", port)) == 0
