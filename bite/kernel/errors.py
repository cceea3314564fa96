"""The root of bite's errors, and the ones the kernel itself raises.

Hierarchy (the rest live in :mod:`bite.errors`, which re-exports these)::

    BiteError                      anything bite raises on purpose
    ├── SpecError                  a bad team spec (bite.errors; carries every problem)
    ├── ConfigError                a bad option or agent configuration (bite.errors)
    │   ├── OutputError            an output file or folder that cannot be written
    │   └── ExampleError           no shipped example of that name, or no room for its copy
    ├── ClosedError                a resource used after it was closed (bite.errors)
    ├── PeerLostError              a teammate or link broke (bite.errors)
    │   └── RouterUnreachable      nothing answers at the router's endpoint yet (retried)
    ├── BusSetupError              a malformed endpoint, a missing file, a port in use (bite.errors)
    ├── RobotUnavailable           the robot driver cannot act (bite.errors)
    ├── WireError                  bad data from the network (bite.errors; counted, dropped)
    ├── MissionTimeout             the mission did not end within its bound (bite.errors)
    ├── MonitorError               the monitor page could not start (bite.errors)
    ├── RecordError                a recording that cannot be written or read (bite.errors)
    ├── ConditionSyntaxError       a condition that does not parse (bite.kernel.conditions)
    ├── TaskworkError              user taskwork raised (construction, setup, run or stop)
    ├── ProtocolError              a protocol or message class declared wrongly (raised at import)
    ├── InterruptAbort             an interrupt with resume: abort ended the mission, naming its cause
    └── InteractionError           a social interaction behavior did not produce a result
        ├── InteractionTimeout     ...within its timeout
        └── InteractionFailed      ...because its rule could not be applied, or a step raised

User code never leaves as a raw exception: a taskwork failure becomes :class:`TaskworkError`
(the original exception is its ``__cause__``, its traceback kept, and :attr:`TaskworkError.where`
names the file and line); a failure inside a protocol step becomes that protocol's
:class:`InteractionFailed`, so the protocol's fallback runs.
"""

from __future__ import annotations

import os
import sysconfig
import traceback

_STDLIB = os.path.normcase(sysconfig.get_paths()["stdlib"])
_HERE = os.path.normcase(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))  # the bite package


def origin(exc: BaseException) -> str:
    """Where ``exc`` was raised, as ``file:line in function``: the innermost frame of user code.

    Frames inside bite and the standard library are skipped, so a ``KeyError`` raised by a dict
    lookup in a taskwork's ``step`` names that line; with no such frame, the innermost one.
    """
    frames = traceback.extract_tb(exc.__traceback__)
    if not frames:
        return "unknown location"
    pick = frames[-1]
    for f in reversed(frames):
        name = os.path.normcase(os.path.abspath(f.filename))
        if not name.startswith((_STDLIB, _HERE)):
            pick = f
            break
    return f"{_short(pick.filename)}:{pick.lineno} in {pick.name}"


def _short(path: str) -> str:
    try:
        rel = os.path.relpath(path)
    except ValueError:
        return path
    return rel if not rel.startswith("..") else path


class BiteError(Exception):
    """Base of every error bite raises on purpose."""


class TaskworkError(BiteError):
    """User taskwork raised while its behavior was built, set up, run or stopped.

    ``behavior`` is the behavior, ``phase`` what was happening (e.g. ``"__init__ of
    mymod:Walk"``), ``where`` the file and line in user code; the original exception is the
    ``__cause__`` (raise it ``from`` the original), so its traceback stays available.
    """

    def __init__(self, behavior: str, error: BaseException, phase: str = "run") -> None:
        self.behavior = behavior
        self.phase = phase
        self.error = error
        self.where = origin(error)
        super().__init__(f"behavior {behavior!r} failed in {phase}: {type(error).__name__}: {error} at {self.where}")


class InterruptAbort(BiteError):
    """An interrupt whose ``resume`` is ``abort`` ran its handler: the mission fails, naming the
    interrupted behavior, the handler and the robot that detected the emergency."""


class ProtocolError(BiteError):
    """A protocol (an Interaction) or a wire message class is declared wrongly.

    Raised when the declaration runs, so at import time: a graph node without a step, a step
    naming no node, a duplicate message tag. ``protocol``, ``node`` and ``step`` name what is
    wrong when it is about one of them; ``file`` and ``line`` say where it was declared.
    """

    def __init__(
        self,
        message: str,
        *,
        protocol: str = "",
        node: str = "",
        step: str = "",
        file: str = "",
        line: int = 0,
    ) -> None:
        where = f"{file}:{line}: " if file else ""
        super().__init__(f"{where}{message}")
        self.protocol = protocol
        self.node = node
        self.step = step
        self.file = file
        self.line = line
        self.reason = message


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
    """The interaction's rule could not be applied (no candidates, no members, a step raised...)."""
