"""One agent's configuration, and how its run ended: typed, validated once, the same everywhere.

:class:`AgentConfig` is everything an agent needs besides the spec file's content: which robot,
which configuration of the spec, how to join Zenoh (:class:`BusSettings`), which robot to drive
(a :class:`~bite.robots.DriverChoice`: a driver's name and its options; None for the one the spec
names for this robot, else ``kinematic``), the inform mode, and the monitoring options. The same
struct is built by ``bite-agent`` from its flags, by ``bite run`` for an in-process team, and
handed as JSON to each ``bite-agent --config-json`` of a team of processes: an option added here
reaches every path, or none.

Validation happens in one place, by msgspec, when a config is decoded or converted
(:func:`agent_config`, :meth:`AgentConfig.from_json`), the driver's options by the driver's own
struct (:func:`bite.robots.driver_options`); :class:`~bite.errors.ConfigError` names the field's
path (``$.driver.model``) and what is wrong. :meth:`AgentConfig.problems` adds the
checks msgspec cannot make (the robot is in the spec, TLS files go together).

:class:`AgentReport` is how one agent's mission ended; :func:`write_report` and
:func:`read_report` are the only code that encodes and decodes it.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from pathlib import Path
from typing import Annotated, Any, Literal

import msgspec

from ..bus import BusConfig, Stats
from ..errors import ConfigError
from ..robots import DriverChoice, driver_options

__all__ = [
    "DEFAULT_ROUTER",
    "AgentConfig",
    "AgentReport",
    "BusSettings",
    "DriverChoice",
    "agent_config",
    "read_report",
    "write_report",
]

DEFAULT_ROUTER = "tcp/127.0.0.1:7447"

InformMode = Literal["focused", "broadcast"]
LogLevel = Literal["debug", "info", "warning", "error"]
Speed = Annotated[float, msgspec.Meta(ge=0.1, le=100.0)]


class BusSettings(msgspec.Struct, frozen=True, kw_only=True):
    """How the agent joins Zenoh: a client of a router by default."""

    mode: Literal["client", "peer"] = "client"
    connect: tuple[str, ...] = ()  # router endpoints; none: DEFAULT_ROUTER, unless zenoh_config names them
    lease_ms: Annotated[int, msgspec.Meta(ge=200)] = 2000
    zenoh_config: str | None = None  # a zenoh client config file (json5); its endpoints apply
    tls_ca: str | None = None
    tls_cert: str | None = None
    tls_key: str | None = None
    share_session: bool = False  # in-process team: one zenoh session for the process (bite.bus.hub)

    def problems(self) -> list[str]:
        """What msgspec cannot check: the TLS options that go together."""
        out = []
        if (self.tls_cert is None) != (self.tls_key is None):
            out.append("tls_cert and tls_key go together")
        if self.tls_cert and not self.tls_ca:
            out.append("tls_cert needs tls_ca")
        return out

    def bus_config(self) -> BusConfig:
        """The bus's own configuration, built in one place, once per settings (the agent's bus,
        its recorder, the checks of its config and of ``bite-agent`` all get the same one)."""
        return _bus_config(self)


@functools.lru_cache(maxsize=64)
def _bus_config(s: BusSettings) -> BusConfig:
    extra = BusConfig.tls(s.tls_ca, s.tls_cert, s.tls_key) if s.tls_ca else {}
    connect = s.connect or (() if s.zenoh_config else (DEFAULT_ROUTER,))
    return BusConfig(
        mode=s.mode,
        connect=connect,
        lease_ms=s.lease_ms,
        config_file=s.zenoh_config,
        extra=extra,
        share_session=s.share_session,
    )


def certificate_name(path: str) -> str | None:
    """The common name of the PEM certificate at ``path``; None when it cannot be read or the
    optional ``cryptography`` package (the ``lab`` extra) is not installed."""
    try:
        from cryptography import x509
        from cryptography.x509.oid import NameOID

        with open(path, "rb") as f:
            cert = x509.load_pem_x509_certificate(f.read())
        names = cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)
    except (ImportError, OSError, ValueError):
        return None
    return str(names[0].value) if names else None


class AgentConfig(msgspec.Struct, frozen=True, kw_only=True):
    """Everything one agent needs, besides what the spec file says."""

    spec: str
    robot: str
    configuration: str | None = None
    bus: BusSettings = BusSettings()
    driver: DriverChoice | None = None  # None: the driver the spec names for this robot, else kinematic
    speed: Speed = 1.0  # the robot's clock runs this many times faster than real time
    inform: InformMode = "focused"
    state_rate: Annotated[float, msgspec.Meta(gt=0, le=100)] = 20.0  # state messages per second while moving
    health_file: str | None = None  # touched while healthy (container health checks)
    record: str | None = None  # write what this agent sees to this MCAP file
    log_level: LogLevel = "info"

    def problems(self, robots: Sequence[str]) -> list[str]:
        """What is wrong beyond the types, given the spec's ``robots``."""
        out = [f"bus: {p}" for p in self.bus.problems()]
        if self.robot not in robots:
            out.insert(0, f"robot {self.robot!r} is not in {self.spec} (robots: {', '.join(robots)})")
        cert = self.bus.tls_cert
        if cert is None and self.bus.zenoh_config:
            from ..bus.session import client_certificate

            cert = client_certificate(self.bus.bus_config())
        holder = certificate_name(cert) if cert else None
        if holder is not None and holder != self.robot and holder in robots:
            out.append(
                f"bus: the certificate {cert} belongs to robot {holder}, not {self.robot}: the router "
                f"would take this agent for {holder} (give robot {self.robot}'s own certificate and key)"
            )
        return out

    def to_json(self) -> bytes:
        """The config as JSON (for ``bite-agent --config-json``)."""
        return msgspec.json.encode(self)

    def driver_options(self) -> msgspec.Struct | None:
        """The chosen driver's validated options (None when the spec decides)."""
        return None if self.driver is None else driver_options(self.driver.kind, self.driver.options)

    @classmethod
    def from_json(cls, data: bytes | str) -> AgentConfig:
        """Decode and validate; :class:`ConfigError` names the path of what is wrong."""
        try:
            cfg = msgspec.json.decode(data, type=cls)
        except (msgspec.ValidationError, msgspec.DecodeError) as exc:
            raise ConfigError(str(exc)) from None
        cfg.driver_options()
        return cfg


def agent_config(**fields: Any) -> AgentConfig:
    """An :class:`AgentConfig` from plain values (nested dicts for ``bus``; ``driver`` as a name,
    a :class:`~bite.robots.DriverChoice` or a mapping, flat ``{"kind": "aibo", "model": ...}`` or
    with ``options``).

    Every field is validated; :class:`ConfigError` names the path of what is wrong.
    """
    if fields.get("driver") is not None:
        fields["driver"] = DriverChoice.of(fields["driver"])
    try:
        cfg = msgspec.convert(fields, AgentConfig, from_attributes=True)
    except msgspec.ValidationError as exc:
        raise ConfigError(str(exc)) from None
    cfg.driver_options()
    return cfg


class AgentReport(msgspec.Struct, kw_only=True):
    """How one agent's mission ended, and what it measured."""

    robot: str
    status: Literal["done", "failed", "stopped"]
    error: str = ""
    stats: Stats = Stats()
    config: AgentConfig | None = None  # what the agent ran with
    traceback: str = ""  # of the failure, when user code raised


def write_report(path: str | Path, report: AgentReport) -> None:
    """Write ``report`` as JSON."""
    Path(path).write_bytes(msgspec.json.encode(report))


def read_report(path: str | Path, robot: str, exit_code: int | None) -> AgentReport:
    """The report an agent process wrote; a failed one naming the exit code if there is none."""
    try:
        return msgspec.json.decode(Path(path).read_bytes(), type=AgentReport)
    except (OSError, msgspec.DecodeError, msgspec.ValidationError):
        return AgentReport(
            robot=robot, status="failed", error=f"agent process exited with code {exit_code} and no report"
        )
