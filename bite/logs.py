"""Logging setup: structlog, JSON when not on a terminal, context bound through contextvars.

Module loggers (``structlog.get_logger`` at import) cache what they assemble on first use, so a
call below the configured level costs a method lookup, not a fresh bound logger each time. What
they cache never goes stale: their output resolves ``sys.stderr`` when it writes (a test harness
swaps and closes its streams), and :func:`configure_logging` and :func:`reset_logging` drop every
cache of bite's module loggers before the configuration changes.
"""

from __future__ import annotations

import logging
import sys
import threading
from collections.abc import MutableMapping
from typing import Any

import structlog

from .kernel import DECISION

__all__ = ["LEVELS", "configure_logging", "reset_logging"]

_write_lock = threading.Lock()


def _decision(logger: Any, method: str, event: MutableMapping[str, Any]) -> MutableMapping[str, Any]:
    """Bind the decision instance the logging task works for, if any."""
    decision = DECISION.get()
    if decision:
        event.setdefault("decision", decision)
    return event


class _Stderr:
    """Writes each rendered event as a line on whatever ``sys.stderr`` is when it writes."""

    def msg(self, message: str) -> None:
        stream = sys.stderr
        with _write_lock:
            stream.write(message + "\n")
            stream.flush()

    log = debug = info = warn = warning = err = error = critical = exception = fatal = failure = msg


_STDERR = _Stderr()


class _Levels:
    """Which levels the configuration keeps, for a hot path to ask before it builds an event.

    A call to a module logger below its level still costs its lookup and the building of its
    arguments: about 20 us of CPU for the telemetry's per-decision ``info`` when the agent's loop
    had slept (an agent logs at ``warning`` by default), against an attribute read here.

    It follows :func:`configure_logging` and :func:`reset_logging` only: code that calls
    ``structlog.configure`` itself at another level should set it too.
    """

    info = True  # structlog's defaults keep everything; configure_logging says otherwise


LEVELS = _Levels()


def _stderr(*args: Any) -> _Stderr:
    """The one stderr writer (it holds no stream, so a cached logger keeps writing where it should)."""
    return _STDERR


def _uncache() -> None:
    """Make bite's module loggers assemble themselves anew from the configuration on next use."""
    for name, module in list(sys.modules.items()):
        if not name.startswith(("bite", "bench")) or module is None:
            continue
        for value in list(vars(module).values()):
            if isinstance(value, structlog._config.BoundLoggerLazyProxy):
                value.__dict__.pop("bind", None)  # the cached bind structlog set on first use


def configure_logging(level: str = "warning", *, json: bool | None = None) -> None:
    """Configure structlog (and stdlib logging) once, for a CLI entry point, on stderr."""
    lvl = getattr(logging, level.upper(), logging.WARNING)
    as_json = not sys.stderr.isatty() if json is None else json
    processors: list[structlog.typing.Processor] = [
        structlog.contextvars.merge_contextvars,
        _decision,
        structlog.processors.add_log_level,
        structlog.processors.TimeStamper(fmt="iso", utc=True),
    ]
    renderer: structlog.typing.Processor = (
        structlog.processors.JSONRenderer() if as_json else structlog.dev.ConsoleRenderer(colors=False)
    )
    _uncache()
    LEVELS.info = lvl <= logging.INFO
    structlog.configure(
        processors=[*processors, structlog.processors.format_exc_info, renderer],
        wrapper_class=structlog.make_filtering_bound_logger(lvl),
        logger_factory=_stderr,
        cache_logger_on_first_use=True,
    )
    logging.basicConfig(level=lvl, stream=sys.stderr, format="%(levelname)s %(name)s: %(message)s")


def reset_logging() -> None:
    """Back to structlog's defaults, with no module logger holding the configuration it cached."""
    _uncache()
    LEVELS.info = True
    structlog.reset_defaults()
