"""Zenoh session setup: modes, endpoints, multicast scouting (off unless asked), lease.

Zenoh exceptions never leave this package, and what they say is made usable
(:mod:`bite.bus.diagnose`): a malformed endpoint, a file the config names that is missing, or a
port that cannot be listened on raises :class:`~bite.errors.BusSetupError` before anything runs;
a session that cannot connect raises :class:`~bite.errors.RouterUnreachable` when nothing answers
at the endpoint (worth retrying) and :class:`~bite.errors.PeerLostError` when something answered
but refused, each naming the endpoint, the reason and what to check.
"""

from __future__ import annotations

import atexit
import json
import os
import socket
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import zenoh

from ..errors import BiteError, BusSetupError, PeerLostError, RouterUnreachable
from .diagnose import TLS_FILES, check_endpoint, clean, explain_connect, explain_listen, missing_files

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
    ``share_session``: the buses of one process with the same mission and settings share one
    session and talk to each other in Python (:mod:`bite.bus.hub`; for a whole team in one
    process; never with a per-robot TLS certificate, which keeps a session of its own).
    """

    mode: str = "client"
    connect: tuple[str, ...] = ()
    listen: tuple[str, ...] = ()
    multicast: bool = False
    lease_ms: int = 2000
    config_file: str | None = None
    extra: Mapping[str, Any] = field(default_factory=dict)
    share_session: bool = False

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
        bad = [p for p in (check_endpoint(e) for e in (*self.connect, *self.listen)) if p]
        if bad:
            raise BusSetupError("; ".join(bad))


def zenoh_config(cfg: BusConfig) -> zenoh.Config:
    """The zenoh Config for ``cfg`` (a config file, if given, is the base).

    Raises BusSetupError for a config zenoh refuses and for every file it names that is missing.
    """
    where = f" in {cfg.config_file}" if cfg.config_file else ""
    if cfg.config_file and not os.path.isfile(cfg.config_file):
        raise BusSetupError(f"the zenoh config file {cfg.config_file} does not exist")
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
        raise BusSetupError(f"bad zenoh configuration{where}: {clean(exc)}") from None
    problem = missing_files(_tls_files(z), cfg.config_file)
    if problem:
        raise BusSetupError(problem)
    return z


def open_session(cfg: BusConfig) -> zenoh.Session:
    """Open a session (blocking: call it from a thread when a loop is running)."""
    z = zenoh_config(cfg)
    for attempt in (1, 2):
        try:
            session = zenoh.open(z)
            break
        except zenoh.ZError as exc:
            error = _open_error(cfg, z, str(exc))
            # something answered just after zenoh failed: a router coming up as we tried; once more
            if attempt == 2 or isinstance(error, (RouterUnreachable, BusSetupError)):
                raise error from None
    _live.add(session)
    return session


def _open_error(cfg: BusConfig, z: zenoh.Config, text: str) -> BiteError:
    """The error to raise for zenoh's refusal ``text`` to open ``cfg``'s session."""
    head = f"cannot open a zenoh {cfg.mode} session"
    listen = list(cfg.listen) or _endpoints(z, "listen")
    connect = list(cfg.connect) or _endpoints(z, "connect")
    if listen and ("listener" in text.lower() or cfg.mode == "router" or not connect):
        where = next((e for e in listen if e in text), listen[0])
        return BusSetupError(f"{head}: cannot listen on {explain_listen(where, text)}")
    if not connect:
        return PeerLostError(f"{head} (no endpoint): {clean(text)}")
    reasons = [explain_connect(e) for e in connect]
    message = f"{head}: " + "; ".join(why for why, _ in reasons)
    return RouterUnreachable(message) if all(silent for _, silent in reasons) else PeerLostError(message)


def client_certificate(cfg: BusConfig) -> str | None:
    """The certificate file this client would present to a TLS router (``--tls-cert``, or the
    ``connect_certificate`` of its zenoh config file); None if none, or the config is bad."""
    try:
        return _tls_files(zenoh_config(cfg)).get("transport/link/tls/connect_certificate")
    except BusSetupError:
        return None


def _tls_files(z: zenoh.Config) -> dict[str, str]:
    out = {}
    for name in TLS_FILES:
        key = f"transport/link/tls/{name}"
        try:
            value = json.loads(z.get_json(key))
        except (zenoh.ZError, ValueError):
            continue
        if isinstance(value, str) and value:
            out[key] = value
    return out


def _endpoints(z: zenoh.Config, which: str) -> list[str]:
    try:
        value = json.loads(z.get_json(f"{which}/endpoints"))
    except (zenoh.ZError, ValueError):
        return []
    if isinstance(value, dict):  # per-mode endpoints: {"router": [...], "peer": [...]}
        value = [e for v in value.values() if isinstance(v, list) for e in v]
    return [str(v) for v in value] if isinstance(value, list) else []


def free_port(host: str = "127.0.0.1") -> int:
    """A TCP port free on ``host`` right now."""
    with socket.socket() as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])
