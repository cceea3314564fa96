"""Why a zenoh session could not be set up, said so that a user knows what to check.

Zenoh's own messages name Rust source files and wrap config errors in ``Json5Err(...)``; a
missing certificate shows as ``Invalid TLS private key file`` without the file's name; and an
agent that cannot connect only learns ``Unable to connect to any of [...]``, whether nothing
listens there, the router speaks TLS to a plain-TCP client, or the handshake was refused. This
module checks what can be checked before opening (endpoint syntax, the files a config names) and,
after a failed open, probes the endpoint to tell those cases apart.
"""

from __future__ import annotations

import errno
import os
import re
import socket

__all__ = ["TLS_FILES", "check_endpoint", "clean", "explain_connect", "explain_listen", "missing_files"]

# the config keys under transport/link/tls that name files, and what each file is
TLS_FILES = {
    "root_ca_certificate": "the CA certificate",
    "listen_certificate": "the router's certificate",
    "listen_private_key": "the router's private key",
    "connect_certificate": "this client's certificate",
    "connect_private_key": "this client's private key",
}
_HOST_PORT = ("tcp", "tls", "udp", "quic", "ws")
_RUST_AT = re.compile(r"\s*\bat /\S+?\.rs:\d+\.?")
_JSON5 = re.compile(
    r'(?:Json5Err\(|JSON error: )Message \{ msg: "(.*?)", location: '
    r"(?:Some\(Location \{ line: (\d+), column: (\d+) \}\)|None) \}\)?",
    re.S,
)


def clean(message: object) -> str:
    """A zenoh error message without Rust source paths or the ``Json5Err(...)`` wrapper."""
    text = _RUST_AT.sub("", str(message))
    text = _JSON5.sub(lambda m: m.group(1) + (f" (line {m.group(2)}, column {m.group(3)})" if m.group(2) else ""), text)
    return " ".join(text.split()).rstrip(".")


def check_endpoint(endpoint: str) -> str | None:
    """What is wrong with ``endpoint`` (``PROTOCOL/HOST:PORT``), or None when it looks right."""
    example = "e.g. tcp/127.0.0.1:7447 or tls/router.lab.local:7447"
    proto, sep, rest = endpoint.partition("/")
    address = rest.split("#", 1)[0].split("?", 1)[0]
    if not sep or not proto or not address:
        return f"endpoint {endpoint!r} is not of the form PROTOCOL/HOST:PORT ({example})"
    if proto in _HOST_PORT:
        host, colon, port = address.rpartition(":")
        if not colon or not host or not port.isdigit() or not 0 <= int(port) <= 65535:
            return f"endpoint {endpoint!r} needs HOST:PORT after {proto}/ with a port 0-65535 ({example})"
    return None


def missing_files(files: dict[str, str], named_in: str | None = None) -> str | None:
    """What is wrong with the files ``files`` names (config key -> path), or None when all can be read."""
    missing, unreadable = [], []
    for key, path in files.items():
        what = f"{TLS_FILES.get(key.rsplit('/', 1)[-1], key)} {path}"
        if not os.path.isfile(path):
            missing.append(what)
        elif not os.access(path, os.R_OK):
            unreadable.append(what)
    if not missing and not unreadable:
        return None
    where = f" named in {named_in}" if named_in else ""
    parts = []
    if missing:
        relative = any(not os.path.isabs(files[k]) for k in files)
        note = f" (relative paths start at {os.getcwd()})" if relative else ""
        folder = os.path.commonpath([os.path.dirname(os.path.abspath(files[k])) for k in files])
        if os.path.dirname(folder) == folder:  # the filesystem's root: no place to suggest for certificates
            folder = "FOLDER"
        parts.append(
            f"files{where} do not exist: {', '.join(missing)}{note}; "
            f"make the certificates with: bite deploy certs SPEC --out {folder}"
        )
    if unreadable:
        parts.append(f"files{where} cannot be read by this user: {', '.join(unreadable)}")
    return "; ".join(parts)


def _host_port(endpoint: str) -> tuple[str, str, int] | None:
    proto, _, rest = endpoint.partition("/")
    host, _, port = rest.split("#", 1)[0].split("?", 1)[0].rpartition(":")
    if proto not in _HOST_PORT or not port.isdigit():
        return None
    return proto, host.strip("[]"), int(port)


def explain_connect(endpoint: str, timeout: float = 1.0) -> tuple[str, bool]:
    """Why a client could not open a session through ``endpoint``, and whether nothing answered there.

    Probes the endpoint with one plain TCP connection (closed at once).
    """
    parsed = _host_port(endpoint)
    if parsed is None or parsed[0] not in ("tcp", "tls"):
        return f"{endpoint}: no session could be opened", True
    proto, host, port = parsed
    try:
        socket.create_connection((host, port), timeout).close()
    except socket.gaierror:  # a network still coming up resolves later: as good as silent
        return f"{endpoint}: the name {host!r} does not resolve (check the router's host name)", True
    except ConnectionRefusedError:
        return (
            f"{endpoint}: nothing listens on {host}:{port} (connection refused); "
            "is the router running, on that address and port?",
            True,
        )
    except OSError as exc:
        why = "timed out" if isinstance(exc, TimeoutError) else exc.strerror or str(exc)
        return f"{endpoint}: {host}:{port} cannot be reached ({why}); check the address, the network, a firewall", True
    if proto == "tcp":
        return (
            f"{endpoint}: {host}:{port} accepts TCP connections but no zenoh session opened over plain TCP; "
            f"if that router uses TLS, connect with tls/{host}:{port} and --tls-ca (or --zenoh-config); "
            "otherwise check that it is a zenoh router",
            False,
        )
    return (
        f"{endpoint}: the router at {host}:{port} answers but the TLS session failed; check that the CA "
        "(root_ca_certificate, --tls-ca) signed the router's certificate, that the certificate names "
        f"{host!r}, and, for mutual TLS, this robot's certificate and key (--tls-cert, --tls-key) from the same CA; "
        "the router's log says which side refused",
        False,
    )


def explain_listen(endpoint: str, error: str) -> str:
    """Why a router could not listen on ``endpoint``, from zenoh's ``error`` text."""
    if "Address already in use" in error or f"os error {errno.EADDRINUSE}" in error:
        return f"{endpoint}: the port is in use (another router or program holds it); stop it or pick another"
    if "Cannot assign requested address" in error or f"os error {errno.EADDRNOTAVAIL}" in error:
        return f"{endpoint}: this machine has no such address; listen on one of its own (or 0.0.0.0)"
    if "Permission denied" in error or f"os error {errno.EACCES}" in error:
        return f"{endpoint}: not allowed to listen there (ports below 1024 need privileges)"
    return f"{endpoint}: {clean(error)}"
