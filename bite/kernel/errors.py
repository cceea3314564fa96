"""The root of bite's errors, and the ones the kernel itself raises.

Hierarchy (the rest live in :mod:`bite.errors`, which re-exports these)::

    BiteError                      anything bite raises on purpose
    ├── SpecError                  a bad team spec (bite.errors; carries every problem)
    ├── ClosedError                a resource used after it was closed (bite.errors)
    ├── PeerLostError              a teammate or link broke (bite.errors)
    │   └── RouterUnreachable      nothing answers at the router's endpoint yet (retried)
    ├── BusSetupError              a malformed endpoint, a missing file, a port in use (bite.errors)
    ├── RobotUnavailable           the robot driver cannot act (bite.errors)
    ├── WireError                  bad data from the network (bite.errors; counted, dropped)
    ├── TaskworkError              a taskwork class raised while running a behavior
    └── InteractionError           a social interaction behavior did not produce a result
        ├── InteractionTimeout     ...within its timeout
        └── InteractionFailed      ...because its rule could not be applied
"""

from __future__ import annotations


class BiteError(Exception):
    """Base of every error bite raises on purpose."""


class TaskworkError(BiteError):
    """A taskwork class raised while its behavior ran."""


class InteractionError(BiteError):
    """A social interaction behavior ended without a result."""

    def __init__(self, protocol: str, instance: str, reason: str) -> None:
        super().__init__(f"{protocol} ({instance}): {reason}")
        self.protocol = protocol
        self.instance = instance
        self.reason = reason


class InteractionTimeout(InteractionError):
    """The interaction did not finish within its timeout."""


class InteractionFailed(InteractionError):
    """The interaction's rule could not be applied (no candidates, no members...)."""
