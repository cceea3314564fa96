"""Logging setup: structlog, JSON when not on a terminal, context bound through contextvars."""

from __future__ import annotations

import logging
import sys
from collections.abc import MutableMapping
from typing import Any

import structlog

from .kernel import DECISION

__all__ = ["configure_logging"]


def _decision(logger: Any, method: str, event: MutableMapping[str, Any]) -> MutableMapping[str, Any]:
    """Bind the decision instance the logging task works for, if any."""
    decision = DECISION.get()
    if decision:
        event.setdefault("decision", decision)
    return event


def _stderr(*args: Any) -> structlog.PrintLogger:
    """A logger on whatever ``sys.stderr`` is now (a test harness swaps and closes its streams)."""
    return structlog.PrintLogger(sys.stderr)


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
    structlog.configure(
        processors=[*processors, structlog.processors.format_exc_info, renderer],
        wrapper_class=structlog.make_filtering_bound_logger(lvl),
        logger_factory=_stderr,
        cache_logger_on_first_use=False,
    )
    logging.basicConfig(level=lvl, stream=sys.stderr, format="%(levelname)s %(name)s: %(message)s")
