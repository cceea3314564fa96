"""Zenoh session setup: modes, endpoints, multicast scouting (off unless asked), lease.

Zenoh exceptions never leave this package: a session that cannot open raises
:class:`~bite.errors.PeerLostError` naming the endpoints it tried.
"""

from __future__ import annotations

import atexit
import json
import socket
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import zenoh

from ..errors import BiteError, PeerLostError

__all__ = ["BusConfig", "close_session", "free_port", "live_sessions", "open_session", "zenoh_config"]

_live: set[zenoh.Session] = set()


def live_sessions() -> int:
    """How many sessions opened here are not closed yet."""
    return len(_live)


def close_session(session: zenoh.Session) -> None:
    """Close a session opened by :func:`open_session` (blocking, idempotent)."""
    _live.discard(session)
    session.close()  # type: ignore[no-untyped-call]


@atexit.register
def _close_leftovers() -> None:
    # a session left open at exit can hang or crash the interpreter (zenoh threads re-entering a
    # finalizing Python): close whatever a caller forgot
    for s in list(_live):
        try:
            close_session(s)
        except zenoh.ZError:
            pass


MODES = ("client", "peer", "router")


@dataclass(frozen=True)
class BusConfig:
    """How an agent (or router) joins Zenoh.

    Robots connect as ``client`` to a router (peers behind one router do not relay through it).
    ``lease_ms`` bounds how long a frozen or cut-off robot looks alive (killed ones vanish at once).
    ``extra`` holds further zenoh config keys (``transport/link/tls/...``) as JSON values.
    """

    mode: str = "client"
    connect: tuple[str, ...] = ()
    listen: tuple[str, ...] = ()
    multicast: bool = False
    lease_ms: int = 2000
    config_file: str | None = None
    extra: Mapping[str, Any] = field(default_factory=dict)

    @staticmethod
    def tls(ca: str, cert: str | None = None, key: str | None = None) -> dict[str, Any]:
        """The ``extra`` keys of a TLS client (mutual TLS when ``cert`` and ``key`` are given)."""
        out: dict[str, Any] = {"transport/link/tls/root_ca_certificate": ca}
        if cert and key:
            out.update(
                {
                    "transport/link/tls/enable_mtls": True,
                    "transport/link/tls/connect_certificate": cert,
                    "transport/link/tls/connect_private_key": key,
                }
            )
        return out

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise BiteError(f"mode must be one of {', '.join(MODES)}, not {self.mode!r}")


def zenoh_config(cfg: BusConfig) -> zenoh.Config:
    """The zenoh Config for ``cfg`` (a config file, if given, is the base)."""
    try:
        z = zenoh.Config.from_file(cfg.config_file) if cfg.config_file else zenoh.Config()
        z.insert_json5("mode", json.dumps(cfg.mode))
        if not cfg.config_file or cfg.connect:
            z.insert_json5("connect/endpoints", json.dumps(list(cfg.connect)))
        if not cfg.config_file or cfg.listen:
            z.insert_json5("listen/endpoints", json.dumps(list(cfg.listen)))
        if not cfg.config_file:
            z.insert_json5("scouting/multicast/enabled", json.dumps(cfg.multicast))
            z.insert_json5("transport/link/tx/lease", json.dumps(cfg.lease_ms))
        for key, value in cfg.extra.items():
            z.insert_json5(key, json.dumps(value))
    except zenoh.ZError as exc:
        raise BiteError(f"bad zenoh configuration: {exc}") from None
    return z


def open_session(cfg: BusConfig) -> zenoh.Session:
    """Open a session (blocking: call it from a thread when a loop is running)."""
    z = zenoh_config(cfg)
    try:
        session = zenoh.open(z)
    except zenoh.ZError as exc:
        where = ", ".join(cfg.connect or cfg.listen) or ", ".join(_endpoints(z)) or "(no endpoint)"
        raise PeerLostError(f"cannot open a zenoh {cfg.mode} session on {where}: {exc}") from None
    _live.add(session)
    return session


def _endpoints(z: zenoh.Config) -> list[str]:
    out = []
    for key in ("connect/endpoints", "listen/endpoints"):
        try:
            value = json.loads(z.get_json(key))
        except (zenoh.ZError, ValueError):
            continue
        if isinstance(value, list):
            out += [str(v) for v in value]
    return out


def free_port(host: str = "127.0.0.1") -> int:
    """A TCP port free on ``host`` right now."""
    with socket.socket() as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])
