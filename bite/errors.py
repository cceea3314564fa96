"""Every error bite raises; the hierarchy is drawn in :mod:`bite.kernel.errors`."""

from __future__ import annotations

from dataclasses import dataclass

from .kernel.errors import (
    BiteError,
    InteractionError,
    InteractionFailed,
    InteractionTimeout,
    InterruptAbort,
    ProtocolError,
    TaskworkError,
)

__all__ = [
    "BiteError",
    "BusSetupError",
    "ClosedError",
    "ConfigError",
    "DroppedError",
    "DuplicateRobotError",
    "ExampleError",
    "InteractionError",
    "InteractionFailed",
    "InteractionTimeout",
    "InterruptAbort",
    "MissionTimeout",
    "MonitorError",
    "OutputError",
    "PeerLostError",
    "Problem",
    "ProtocolError",
    "RecordError",
    "RobotUnavailable",
    "RouterUnreachable",
    "SpecError",
    "SpecMismatchError",
    "TaskworkError",
    "WireError",
]


@dataclass(frozen=True, slots=True)
class Problem:
    """One thing wrong with a spec: the file, the path inside it, and what is wrong."""

    file: str
    path: str
    message: str

    def __str__(self) -> str:
        return f"{self.file}: {self.path}: {self.message}" if self.path else f"{self.file}: {self.message}"


class SpecError(BiteError):
    """A team spec was refused; ``problems`` lists everything wrong with it."""

    def __init__(self, problems: list[Problem]) -> None:
        self.problems = problems
        super().__init__("\n".join(str(p) for p in problems))


class MonitorError(BiteError):
    """The monitor could not start (the port is taken, the address is not local)."""


class ConfigError(BiteError):
    """A bad option or agent configuration; the message names the field (``$.driver.model``)."""


class DuplicateRobotError(ConfigError):
    """Another agent already runs this robot in this mission (bad input: exit 2)."""


class OutputError(ConfigError):
    """An output asked for (a file, a folder) cannot be written: found before the work starts (exit 2)."""


class ExampleError(ConfigError):
    """No shipped example of that name, or it cannot be copied where asked (exit 2)."""


class SpecMismatchError(ConfigError):
    """A teammate runs another spec or configuration than this robot (bad input: exit 2)."""


class MissionTimeout(BiteError):
    """The mission did not end within its bound (``settings.mission_timeout``)."""


class ClosedError(BiteError):
    """A resource (bus, driver) was used after it was closed."""


class PeerLostError(BiteError):
    """A teammate or the link to the team was lost."""


class DroppedError(PeerLostError):
    """This robot was out of reach (stopped or cut off) long enough for its team to drop it."""


class RouterUnreachable(PeerLostError):
    """Nothing answers at the router's endpoint yet (an agent may start before its router: retried)."""


class BusSetupError(BiteError):
    """The bus cannot be set up as asked: a malformed endpoint, a missing file, a port in use (bad input)."""


class RobotUnavailable(BiteError):
    """The robot driver cannot act."""


class WireError(BiteError):
    """Data from the network that is not a valid message (counted and dropped by receivers)."""


class RecordError(BiteError):
    """A recording cannot be written or read (not an MCAP file, not a bite recording, a clash)."""
