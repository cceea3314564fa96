"""One robot's puts on a zenoh session: fixed keys through publishers declared once.

A key a robot puts under again and again (its state, its decision records, its informs) goes
through a publisher declared once, cheaper per put, that puts nothing on the wire while no
subscriber matches. A key often without any subscriber (decision records, heard only while a
monitor runs) is *unheard*: its put is skipped while zenoh says no subscriber matches
(:class:`Heard`), so it costs nothing instead of a call into zenoh (some 20 us of the caller's
CPU after the loop was idle, the same to read the matching status). Every other key is a plain
``session.put``. High priority is reliable and blocks when congested; low priority is dropped.
"""

from __future__ import annotations

import threading
import time
from typing import Any

import structlog
import zenoh

from ..errors import ClosedError

__all__ = ["PUBLISHER_SETTLE", "Heard", "Publishers"]

_log = structlog.get_logger("bite.bus")

PUBLISHER_SETTLE = 1.0  # seconds before a new publisher's matching status is trusted to skip a put


class Heard:
    """Whether any subscriber matches a publisher, as zenoh last said, read without calling zenoh.

    Zenoh tells a matching listener when the status changes, never the status it starts with,
    and learns of a new publisher's subscribers from the router a moment after it is declared
    (sending everything meanwhile). So a publisher counts as heard until ``PUBLISHER_SETTLE``
    has passed; then its status is read once, and the listener keeps it from there.
    """

    __slots__ = ("_lock", "_pub", "heard", "listener", "settle_at")

    def __init__(self, pub: zenoh.Publisher) -> None:
        self._pub: Any = pub  # Any: the stub says its matching status is a bool (it has .matching) and
        # leaves undeclare untyped
        self._lock = threading.Lock()  # the one read and the listener's news never cross
        self.heard: bool | None = None  # None: not read yet
        self.settle_at = time.monotonic() + PUBLISHER_SETTLE
        self.listener: Any = pub.declare_matching_listener(self._changed)

    def _changed(self, status: Any) -> None:  # on zenoh's thread
        with self._lock:
            self.heard = bool(status.matching)

    def now(self) -> bool:
        """Whether a put now may reach a subscriber."""
        heard = self.heard
        if heard is None:
            if time.monotonic() < self.settle_at:
                return True
            with self._lock:  # a change reported meanwhile is not overwritten by an older read
                if self.heard is None:
                    self.heard = bool(self._pub.matching_status.matching)
                heard = self.heard
        return heard


class Publishers:
    """The puts of one robot on ``session`` (on the loop thread)."""

    def __init__(self, session: zenoh.Session) -> None:
        self.session = session
        # (key, high, remote) -> the publisher of a fixed key, and who hears it (an unheard key's)
        self._fixed: dict[tuple[str, bool, bool], tuple[Any, Heard | None]] = {}  # Any: see Heard
        self.unheard = 0  # puts skipped while no subscriber matched

    def put(
        self,
        key: str,
        data: bytes,
        *,
        high: bool,
        remote: bool = False,
        attachment: bytes | None = None,
        fixed: bool = False,
        unheard: bool = False,
        express: bool = False,
    ) -> None:
        """Put ``data`` under ``key`` (``remote``: not to this session's own subscribers;
        ``fixed``, ``unheard``: see the module; ``express``: at once, not batched with what
        follows); ClosedError if zenoh refuses."""
        try:
            fix = self._fixed.get((key, high, remote)) if fixed else None
            if fix is not None:
                pub, heard = fix
                if heard is None or heard.now():
                    pub.put(data, attachment=attachment)
                else:
                    self.unheard += 1
                return
            prio = zenoh.Priority.DATA_HIGH if high else zenoh.Priority.DATA_LOW
            congestion = zenoh.CongestionControl.BLOCK if high else zenoh.CongestionControl.DROP
            where = zenoh.Locality.REMOTE if remote else zenoh.Locality.ANY
            if fixed:
                pub = self.session.declare_publisher(
                    key, priority=prio, congestion_control=congestion, allowed_destination=where
                )
                self._fixed[(key, high, remote)] = (pub, Heard(pub) if unheard else None)
                pub.put(data, attachment=attachment)
            else:
                self.session.put(
                    key,
                    data,
                    priority=prio,
                    congestion_control=congestion,
                    allowed_destination=where,
                    attachment=attachment,
                    express=express or None,
                )
        except zenoh.ZError as exc:
            raise ClosedError(f"put on {key} failed: {exc}") from None

    def heard(self) -> list[Heard]:
        """Who hears each unheard key's publisher (for tests and diagnostics)."""
        return [h for _, h in self._fixed.values() if h is not None]

    def close(self) -> None:
        """Undeclare every publisher (idempotent)."""
        fixed, self._fixed = self._fixed, {}
        try:
            for pub, heard in fixed.values():
                if heard is not None:
                    heard.listener.undeclare()
                pub.undeclare()
        except zenoh.ZError as exc:
            _log.warning("undeclare_failed", error=str(exc))
