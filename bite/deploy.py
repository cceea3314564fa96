"""Deployment files generated from a spec: lab certificates, router and client configs, compose.

The spec names the robots, so it is the one place a deployment's robots are set:

- :func:`make_certs` makes a lab CA and one certificate per robot, per router and per operator
  (common name = the id, so the router's ACL can tell robots apart);
- :func:`router_config` is a zenoh router config (for ``zenohd`` and ``bite router --config``):
  mutual TLS listeners, multicast scouting off, a bounded message size, and a deny-by-default ACL in
  which each robot may publish only under keys ending in its own id and hear its team's traffic,
  of which a message sent to one robot's inbox reaches that robot alone, and an operator
  (``bite monitor``, recorders) may subscribe to the whole mission and publish nothing;
- :func:`client_config` is the matching config of one robot's agent;
- :func:`mesh_configs` is a router per site (the lab config of each, linked to the others over
  mutual TLS and naming them as trunks) and the client configs of the robots at each site;
- :func:`compose` is a docker-compose file: a zenoh router, the simulated AIBO world and one agent
  container per robot.
"""

from __future__ import annotations

import datetime
import ipaddress
import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .bus.keyexpr import Keys
from .robots.aibo.protocol import PORTS
from .spec import Team

__all__ = [
    "MAX_MESSAGE_SIZE",
    "ZENOH_VERSION",
    "Site",
    "client_config",
    "compose",
    "make_certs",
    "mesh_configs",
    "mesh_problems",
    "router_config",
    "write_lab_configs",
]

ZENOH_VERSION = "1.10.2"  # the eclipse/zenoh image matching the Python package
MAX_MESSAGE_SIZE = 131072  # bytes; bite's own cap is 64 KiB of payload


def make_certs(out: Path, robots: Sequence[str], *, routers: Sequence[str] = ("router",),
               operators: Sequence[str] = ("operator",), hosts: Sequence[str] = ("localhost", "127.0.0.1"),
               days: int = 365) -> list[Path]:  # fmt: skip
    """Write ``ca.pem``/``ca.key`` and ``<name>.pem``/``<name>.key`` for every name; return the files.

    Needs the ``cryptography`` package (``pip install 'bite[lab]'``). Keys are written 0600.
    """
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

    out.mkdir(parents=True, exist_ok=True)
    now = datetime.datetime.now(datetime.UTC)
    valid = (now - datetime.timedelta(minutes=5), now + datetime.timedelta(days=days))

    def key_file(name: str, key: ec.EllipticCurvePrivateKey) -> Path:
        p = out / f"{name}.key"
        p.write_bytes(
            key.private_bytes(
                serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8, serialization.NoEncryption()
            )
        )
        p.chmod(0o600)
        return p

    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca_name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, "bite-lab-ca")])
    ca = (
        x509.CertificateBuilder().subject_name(ca_name).issuer_name(ca_name).public_key(ca_key.public_key())
        .serial_number(x509.random_serial_number()).not_valid_before(valid[0]).not_valid_after(valid[1])
        .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
        .add_extension(x509.KeyUsage(False, False, False, False, False, True, True, False, False), critical=True)
        .sign(ca_key, hashes.SHA256())
    )  # fmt: skip
    files = [key_file("ca", ca_key)]
    (out / "ca.pem").write_bytes(ca.public_bytes(serialization.Encoding.PEM))
    files.append(out / "ca.pem")
    sans: list[x509.GeneralName] = []
    for h in hosts:
        try:
            sans.append(x509.IPAddress(ipaddress.ip_address(h)))
        except ValueError:
            sans.append(x509.DNSName(h))
    for name in [*routers, *robots, *operators]:
        key = ec.generate_private_key(ec.SECP256R1())
        cert = (
            x509.CertificateBuilder().subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, name)]))
            .issuer_name(ca_name).public_key(key.public_key()).serial_number(x509.random_serial_number())
            .not_valid_before(valid[0]).not_valid_after(valid[1])
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .add_extension(x509.SubjectAlternativeName([*sans, x509.DNSName(name)]), critical=False)
            .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]),
                           critical=False)
            .sign(ca_key, hashes.SHA256())
        )  # fmt: skip
        files.append(key_file(name, key))
        (out / f"{name}.pem").write_bytes(cert.public_bytes(serialization.Encoding.PEM))
        files.append(out / f"{name}.pem")
    return files


def _acl(mission: str, robots: Sequence[str], operators: Sequence[str], trunk: Sequence[str] = ()) -> dict[str, Any]:
    keys = Keys(mission)
    rules: list[dict[str, Any]] = []
    policies = []
    subjects = []
    for r in robots:
        rules.append(
            {
                "id": f"{r}-speaks-for-itself",
                "permission": "allow",
                "flows": ["ingress"],
                "messages": ["put", "delete"],
                "key_exprs": list(keys.published_by(r)),
            }
        )
        rules.append(
            {
                "id": f"{r}-alive",
                "permission": "allow",
                "flows": ["ingress"],
                "messages": ["liveliness_token"],
                "key_exprs": list(keys.tokens_of(r)),
            }
        )
        rules.append(
            {  # the inbox rule: what is meant for one member reaches that member alone
                "id": f"{r}-hears-team",
                "permission": "allow",
                "flows": ["egress"],
                "messages": ["put", "delete"],
                "key_exprs": list(keys.subscriptions(r)),
            }
        )
        rules.append(
            {  # a new member of a subteam asks what was sent there: a robot answers with its own messages
                "id": f"{r}-answers",
                "permission": "allow",
                "flows": ["ingress"],
                "messages": ["reply"],
                "key_exprs": list(keys.published_by(r)[:3]),
            }
        )
        subjects.append({"id": f"robot-{r}", "cert_common_names": [r]})
        policies.append(
            {
                "rules": [
                    *(f"{r}-speaks-for-itself", f"{r}-alive", f"{r}-hears-team", f"{r}-answers"),
                    *("listen-to-team", "hear-alive", "learn-listeners", "ask-team"),
                ],
                "subjects": [f"robot-{r}"],
            }
        )
    rules.append(
        {
            "id": "listen-to-team",
            "permission": "allow",
            "flows": ["ingress"],
            "messages": ["declare_subscriber", "declare_liveliness_subscriber", "liveliness_query"],
            "key_exprs": list(keys.subscriptions()),
        }
    )
    rules.append(
        {  # subteam members hold a queryable on its keys and a new member asks it (bite.bus.replay)
            "id": "ask-team",
            "permission": "allow",
            "flows": ["ingress", "egress"],
            "messages": ["declare_queryable", "query"],
            "key_exprs": [keys.team_all()],
        }
    )
    rules.append(
        {  # a robot's publishers put only while someone subscribes: the router must tell them who does
            "id": "learn-listeners",
            "permission": "allow",
            "flows": ["egress"],
            "messages": ["declare_subscriber"],
            "key_exprs": [keys.mission_all()],
        }
    )
    rules.append(
        {
            "id": "hear-alive",
            "permission": "allow",
            "flows": ["egress"],
            "messages": ["liveliness_token", "reply"],
            "key_exprs": [keys.mission_all()],
        }
    )
    rules.append(
        {  # operators' monitors hear everything, inboxes included
            "id": "hear-team",
            "permission": "allow",
            "flows": ["egress"],
            "messages": ["put", "delete", "liveliness_token", "reply"],
            "key_exprs": [keys.mission_all()],
        }
    )
    if operators:
        rules.append(  # monitors and recorders: subscribe to the whole mission, publish nothing
            {
                "id": "operators-watch",
                "permission": "allow",
                "flows": ["ingress"],
                "messages": ["declare_subscriber", "declare_liveliness_subscriber", "liveliness_query"],
                "key_exprs": [keys.mission_all()],
            }
        )
        subjects.append({"id": "operators", "cert_common_names": list(operators)})
        policies.append({"rules": ["listen-to-team", "operators-watch", "hear-team"], "subjects": ["operators"]})
    if trunk:
        rules.append(
            {
                "id": "trunk",
                "permission": "allow",
                "flows": ["ingress", "egress"],
                "messages": [
                    "put",
                    "delete",
                    "declare_subscriber",
                    "liveliness_token",
                    "declare_liveliness_subscriber",
                    "liveliness_query",
                    "declare_queryable",
                    "query",
                    "reply",
                ],
                "key_exprs": [keys.mission_all()],
            }
        )
        subjects.append({"id": "routers", "cert_common_names": list(trunk)})
        policies.append({"rules": ["trunk"], "subjects": ["routers"]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects, "policies": policies}


def router_config(team: Team, certs: str, listen: Sequence[str] = ("tls/127.0.0.1:7447",),
                  connect: Sequence[str] = (), operators: Sequence[str] = ("operator",),
                  name: str = "router", trunk: Sequence[str] = ()) -> dict[str, Any]:  # fmt: skip
    """A secured router config for ``team`` (certificate paths under ``certs``).

    ``trunk`` names the certificates of the other rooms' routers this one is meshed with: they may
    carry the mission's traffic both ways (each router still checks its own robots).
    """
    tls = {
        "root_ca_certificate": f"{certs}/ca.pem",
        "listen_private_key": f"{certs}/{name}.key",
        "listen_certificate": f"{certs}/{name}.pem",
        "enable_mtls": True,
        "verify_name_on_connect": True,
    }
    if connect:  # a router of another room: this one connects to it as a client of the CA too
        tls.update({"connect_private_key": f"{certs}/{name}.key", "connect_certificate": f"{certs}/{name}.pem"})
    return {
        "mode": "router",
        "listen": {"endpoints": list(listen)},
        "connect": {"endpoints": list(connect)},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": True}},
        "adminspace": {"enabled": False},
        "transport": {
            "link": {
                "protocols": ["tls"],
                "tls": tls,
                "rx": {"max_message_size": MAX_MESSAGE_SIZE},
                "tx": {"lease": 2000},
            }
        },
        "access_control": _acl(team.spec.mission, team.robots, operators, trunk),
    }


def client_config(robot: str, certs: str, connect: Sequence[str] = ("tls/localhost:7447",)) -> dict[str, Any]:
    """The zenoh config of ``robot``'s agent for a secured router (``bite-agent --zenoh-config``)."""
    return {
        "mode": "client",
        "connect": {"endpoints": list(connect)},
        "scouting": {"multicast": {"enabled": False}},
        "transport": {
            "link": {
                "tls": {
                    "root_ca_certificate": f"{certs}/ca.pem",
                    "enable_mtls": True,
                    "connect_private_key": f"{certs}/{robot}.key",
                    "connect_certificate": f"{certs}/{robot}.pem",
                },
                "tx": {"lease": 2000},
            }
        },
    }


@dataclass(frozen=True)
class Site:
    """One site of a mesh: its router's certificate name and where the others reach it
    (``tls/host:port``; the router's certificate must name ``host``)."""

    name: str
    endpoint: str

    @property
    def port(self) -> str:
        """The port of the endpoint (the router listens on it)."""
        return self.endpoint.rpartition(":")[2]


def mesh_problems(team: Team, sites: Sequence[Site], place: Mapping[str, str]) -> list[str]:
    """What is wrong with a mesh of ``sites`` placing robots by ``place`` (robot -> site)."""
    out = []
    names = [s.name for s in sites]
    if len(sites) < 2:
        out.append("a mesh has at least two sites")
    if len(set(names)) != len(names):
        out.append(f"site names repeat: {', '.join(names)}")
    for s in sites:
        host, _, port = s.endpoint.removeprefix("tls/").rpartition(":")
        if not s.endpoint.startswith("tls/") or not host or not port.isdigit():
            out.append(f"site {s.name}: {s.endpoint!r} is not tls/HOST:PORT (routers link over mutual TLS)")
    for robot, site in place.items():
        if robot not in team.robots:
            out.append(f"placed robot {robot!r} is not in the spec (robots: {', '.join(team.robots)})")
        if site not in names:
            out.append(f"robot {robot} placed at unknown site {site!r} (sites: {', '.join(names)})")
    return out


def mesh_configs(
    team: Team,
    certs: str,
    sites: Sequence[Site],
    place: Mapping[str, str] | None = None,
    bind: str = "0.0.0.0",
    operators: Sequence[str] = ("operator",),
) -> dict[str, dict[str, Any]]:
    """Per site: ``router`` (its lab config), ``agents`` (robot -> client config) and ``operator``.

    Every router listens on ``tls/<bind>:<its port>`` and carries the lab ACL for every robot of
    the team (a robot may join any site's router; each router checks the robots it serves), and
    names the other sites' routers as trunks. Site *i* connects to the sites before it, so every
    pair of sites has one link of its own (a full mesh: losing one site leaves the others linked).
    Robots go to the site ``place`` gives them, the others round-robin over the sites in order.
    Raises ValueError listing every problem (:func:`mesh_problems`).
    """
    place = dict(place or {})
    problems = mesh_problems(team, sites, place)
    if problems:
        raise ValueError("; ".join(problems))
    free = [r for r in team.robots if r not in place]
    where = {**{r: sites[i % len(sites)].name for i, r in enumerate(free)}, **place}
    out: dict[str, dict[str, Any]] = {}
    for i, site in enumerate(sites):
        others = [s.name for s in sites if s.name != site.name]
        router = router_config(
            team,
            certs,
            [f"tls/{bind}:{site.port}"],
            [s.endpoint for s in sites[:i]],
            operators=operators,
            name=site.name,
            trunk=others,
        )
        agents = {r: client_config(r, certs, [site.endpoint]) for r in team.robots if where[r] == site.name}
        out[site.name] = {
            "router": router,
            "agents": agents,
            "operator": client_config(operators[0], certs, [site.endpoint]) if operators else None,
        }
    return out


def compose(team: Team, spec_in_image: str, *, stride: int = 100, speed: float = 1.0) -> dict[str, Any]:
    """A docker-compose file: router, simulated AIBO world, one agent per robot of ``team``.

    It runs on Compose v1 (1.29, Debian bookworm's ``docker-compose``) and v2 alike: no top-level
    ``name:`` (v1 rejects it; give the project name with ``-p``). The image is built once, by the
    simulator's service; the agents run that image and never pull it. The simulator's health check
    probes every robot's console port, which no agent uses (an agent holds its robot's Controller
    port for the whole mission, and a simulated robot serves one client per port).
    """
    image = {"image": "bite:latest"}
    consoles = [PORTS.console + i * stride for i in range(len(team.robots))]
    probe = f"import socket; [socket.create_connection(('127.0.0.1', p), 2).close() for p in {consoles}]"
    services: dict[str, Any] = {
        "zenohd": {
            "image": f"eclipse/zenoh:{ZENOH_VERSION}",
            "restart": "unless-stopped",
            "command": ["--no-multicast-scouting", "-l", "tcp/0.0.0.0:7447"],
            "environment": ["RUST_LOG=info"],
        },
        "aibo-sim": {
            "build": {"context": "../..", "dockerfile": "deployments/Dockerfile"},
            **image,
            "entrypoint": ["bite"],
            "command": [
                "aibo-sim",
                "--spec",
                spec_in_image,
                "--bind",
                "0.0.0.0",
                "--port-stride",
                str(stride),
                "--speed",
                str(speed),
            ],
            "healthcheck": {
                "test": ["CMD", "python", "-c", probe],
                "interval": "2s",
                "timeout": "3s",
                "retries": 5,
            },
        },
    }
    for i, robot in enumerate(team.robots):
        services[f"agent-{robot}"] = {
            **image,
            "pull_policy": "never",
            "command": [
                "--spec",
                spec_in_image,
                "--robot",
                robot,
                "--connect",
                "tcp/zenohd:7447",
                "--driver",
                "aibo",
                "--aibo-host",
                "aibo-sim",
                "--port-offset",
                str(i * stride),
                "--speed",
                str(speed),
                "--health-file",
                "/tmp/bite-health",
            ],
            "depends_on": {"zenohd": {"condition": "service_started"}, "aibo-sim": {"condition": "service_healthy"}},
        }
    return {"services": services}


def write_lab_configs(
    team: Team,
    folder: Path,
    certs: str,
    listen: str,
    connect: str,
    *,
    mesh: Sequence[str] = (),
    name: str = "router",
    trunk: Sequence[str] = (),
) -> Path:
    """Write the secured router config (``router.json5``, or ``NAME.json5``), one client config
    per robot (``agent-<robot>.json5``) and the operator's (``operator.json5``: the router lets it
    subscribe, never publish) into ``folder``; returns the router's file. ``OSError`` if it cannot."""
    folder.mkdir(parents=True, exist_ok=True)
    router_file = folder / ("router.json5" if name == "router" else f"{name}.json5")
    config = router_config(team, certs, [listen], list(mesh), name=name, trunk=list(trunk))
    router_file.write_text(json.dumps(config, indent=2) + "\n")
    for who in (*team.robots, "operator"):
        file = folder / (f"agent-{who}.json5" if who != "operator" else "operator.json5")
        file.write_text(json.dumps(client_config(who, certs, [connect]), indent=2) + "\n")
    return router_file
