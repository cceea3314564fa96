"""Logging setup: structlog, JSON when not on a terminal, context bound through contextvars.

Repeated warnings are rate-limited (:class:`RepeatLimit`): a flood of bad messages from the
network must not turn into tens of thousands of log lines. Beyond ``BURST`` warnings of one kind
(event name and the start of its ``reason``) within ``WINDOW`` seconds, the rest are dropped and
counted; the next one of that kind after the window carries ``repeats_suppressed=N``, and at the
end of the process every count still pending is logged as ``log_repeats_suppressed``.

Module loggers (``structlog.get_logger`` at import) cache what they assemble on first use, so a
call below the configured level costs a method lookup, not a fresh bound logger each time. What
they cache never goes stale: their output resolves ``sys.stderr`` when it writes (a test harness
swaps and closes its streams), and :func:`configure_logging` and :func:`reset_logging` drop every
cache of bite's module loggers before the configuration changes.
"""

from __future__ import annotations

import atexit
import logging
import sys
import threading
import time
from collections.abc import MutableMapping
from typing import Any

import structlog

from .kernel import DECISION

__all__ = ["BURST", "LEVELS", "WINDOW", "RepeatLimit", "configure_logging", "flush_repeats", "reset_logging"]

BURST = 20  # warnings of one kind logged per window, before the rest are counted instead
WINDOW = 10.0  # seconds
_KINDS = 1024  # kinds tracked at once (bounded: reasons can name senders)

_write_lock = threading.Lock()


def _decision(logger: Any, method: str, event: MutableMapping[str, Any]) -> MutableMapping[str, Any]:
    """Bind the decision instance the logging task works for, if any."""
    decision = DECISION.get()
    if decision:
        event.setdefault("decision", decision)
    return event


class RepeatLimit:
    """A structlog processor: at most ``burst`` warnings of one kind per ``window`` seconds.

    A kind is the event name and the first 24 characters of its ``reason`` (or ``why``), so a
    refused oversized payload and a refused malformed one are counted apart. What it drops it
    counts; :meth:`pending` gives those counts not yet logged.
    """

    def __init__(self, burst: int = BURST, window: float = WINDOW, clock: Any = time.monotonic) -> None:
        self.burst = burst
        self.window = window
        self._clock = clock
        self._lock = threading.Lock()
        self._kinds: dict[tuple[str, str], list[Any]] = {}  # kind -> [window start, seen, suppressed, reason]

    def __call__(self, logger: Any, method: str, event: MutableMapping[str, Any]) -> MutableMapping[str, Any]:
        if method not in ("warning", "warn"):
            return event
        reason = str(event.get("reason", event.get("why", "")))
        kind = (str(event.get("event", "")), reason[:24])
        now = self._clock()
        with self._lock:
            k = self._kinds.get(kind)
            if k is None or now - k[0] >= self.window:
                if k is not None and k[2]:
                    event["repeats_suppressed"] = k[2]  # of this kind, in the window just over
                self._kinds[kind] = [now, 1, 0, reason]
                while len(self._kinds) > _KINDS:
                    del self._kinds[next(iter(self._kinds))]
                return event
            k[1] += 1
            if k[1] <= self.burst:
                return event
            k[2] += 1
        raise structlog.DropEvent

    def clear(self) -> None:
        """Forget every kind and count (a new logging configuration)."""
        with self._lock:
            self._kinds.clear()

    def pending(self) -> list[tuple[str, str, int]]:
        """(event, reason, count) of the warnings dropped and not yet summed up in the log; clears them."""
        with self._lock:
            out = [(kind[0], k[3], k[2]) for kind, k in self._kinds.items() if k[2]]
            for k in self._kinds.values():
                k[2] = 0
        return out


_REPEATS = RepeatLimit()


def flush_repeats() -> None:
    """Log how many warnings of each kind were dropped and not yet summed up (at the process's end)."""
    log = structlog.get_logger("bite.logs")
    for name, reason, n in _REPEATS.pending():
        log.warning("log_repeats_suppressed", repeated=name, reason=reason, count=n)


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
        _REPEATS,
        structlog.processors.TimeStamper(fmt="iso", utc=True),
    ]
    renderer: structlog.typing.Processor = (
        structlog.processors.JSONRenderer() if as_json else structlog.dev.ConsoleRenderer(colors=False)
    )
    _uncache()
    _REPEATS.clear()
    LEVELS.info = lvl <= logging.INFO
    structlog.configure(
        processors=[*processors, structlog.processors.format_exc_info, renderer],
        wrapper_class=structlog.make_filtering_bound_logger(lvl),
        logger_factory=_stderr,
        cache_logger_on_first_use=True,
    )
    logging.basicConfig(level=lvl, stream=sys.stderr, format="%(levelname)s %(name)s: %(message)s")
    atexit.unregister(flush_repeats)
    atexit.register(flush_repeats)


def reset_logging() -> None:
    """Back to structlog's defaults, with no module logger holding the configuration it cached."""
    _uncache()
    _REPEATS.clear()
    LEVELS.info = True
    structlog.reset_defaults()
