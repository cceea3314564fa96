"""Lab mode for ``bite chaos``: a PKI in the run's folder, the secured router, each party's TLS.

In lab mode a run is deployed as ``bite deploy certs`` and ``bite deploy lab-config`` would deploy
it: a CA and one certificate per robot (common name = the robot id), one for the router, one for
the operator (the harness's tap and witness, which only listen) and one for :data:`STRANGER`, a
client the CA vouches for but the ACL names nowhere. The router listens with mutual TLS on a free
loopback port, under the deny-by-default ACL of :func:`bite.deploy.router_config`, in which a
robot may publish and declare liveliness only under its own id. The link proxies relay the TLS
bytes unchanged (they shape TCP, never read it), so a robot's certificate is checked end to end.

:meth:`Lab.make` writes everything under ``<run folder>/pki`` and ``<run folder>/router.json5``;
:meth:`Lab.agent_tls` gives a robot's ``BusSettings`` fields, :meth:`Lab.client` a ``BusConfig``
for a harness client holding one of the certificates.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

from ..bus import BusConfig
from ..deploy import make_certs, router_config
from ..spec import Team

__all__ = ["OPERATOR", "ROUTER", "STRANGER", "Lab"]

STRANGER = "mallory"  # holds a valid lab certificate; no ACL subject names it
OPERATOR = "operator"  # the harness's listeners: the tap and the witness
ROUTER = "router"


@dataclass(frozen=True)
class Lab:
    """The certificates and router config of one lab-mode run."""

    certs: Path
    router_file: Path
    port: int

    @classmethod
    def make(cls, team: Team, folder: Path, port: int) -> Lab:
        """A fresh PKI under ``folder/pki`` and a router config listening on 127.0.0.1:``port``."""
        certs = folder / "pki"
        make_certs(certs, [*team.robots, STRANGER], routers=(ROUTER,), operators=(OPERATOR,), hosts=("127.0.0.1",))
        config = router_config(team, str(certs), [f"tls/127.0.0.1:{port}"], operators=(OPERATOR,), name=ROUTER)
        router_file = folder / "router.json5"
        router_file.write_text(json.dumps(config, indent=1))
        return cls(certs, router_file, port)

    @staticmethod
    def endpoint(port: int) -> str:
        """The TLS endpoint of a loopback port (the router's, or a proxy's in front of it)."""
        return f"tls/127.0.0.1:{port}"

    def files(self, name: str) -> tuple[str, str, str]:
        """The CA, certificate and key files of ``name`` (a robot, the operator or the stranger)."""
        return str(self.certs / "ca.pem"), str(self.certs / f"{name}.pem"), str(self.certs / f"{name}.key")

    def agent_tls(self, robot: str) -> dict[str, str]:
        """The ``BusSettings`` fields that make ``robot``'s agent connect with its own certificate."""
        ca, cert, key = self.files(robot)
        return {"tls_ca": ca, "tls_cert": cert, "tls_key": key}

    def client(self, name: str, lease_ms: int, port: int | None = None) -> BusConfig:
        """A client of the router (or of the proxy on ``port``) holding ``name``'s certificate."""
        ca, cert, key = self.files(name)
        return BusConfig(
            connect=(self.endpoint(port or self.port),), lease_ms=lease_ms, extra=BusConfig.tls(ca, cert, key)
        )
