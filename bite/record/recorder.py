"""Writing a mission to an MCAP file: every event a :class:`~bite.bus.Tap` sees, and fact changes.

A :class:`Recorder` owns one file. :meth:`Recorder.write` records one :class:`~bite.bus.Event`
(on the channel :mod:`bite.record.channels` gives it, plus ``/pose`` for a state with a pose);
:meth:`Recorder.fact` records a local fact change that the agent reports. :meth:`Recorder.record`
consumes an async stream of events until it ends or is cancelled, and :meth:`Recorder.record_tap`
opens a Tap on the mission and records it: run either beside an agent or a team in the same
TaskGroup, then close the recorder.

Memory stays bounded: messages go into one chunk of at most ``chunk_bytes`` that is compressed
(zstd) and written out when full, and at least every ``flush_s`` seconds while events arrive, so
a killed process loses at most that much. Closing (also on Ctrl-C, through ``with`` or
``finally``) writes the summary and the index that make the file seekable.
"""

from __future__ import annotations

import asyncio
import json
import math
import time
from collections.abc import AsyncIterator, Callable
from pathlib import Path
from typing import IO, Any

import msgspec
import structlog
from mcap.writer import CompressionType, Writer

from ..bus import BusConfig, Event, RobotState, Tap
from ..errors import RecordError
from .channels import (
    FACT,
    MEMBERSHIP,
    POSE,
    event_topic,
    fact_body,
    fact_schema,
    membership_schema,
    message_schema,
    pose_schema,
    tag_of,
)

__all__ = ["PROFILE", "Recorder", "record"]

PROFILE = "bite"  # the MCAP header's profile; metadata "bite" holds the mission and the writer version

FactValue = float | int | bool | str

_log = structlog.get_logger("bite.record")
_REFUSED = -1  # the channel id of a topic that is not recorded


def _version() -> str:
    from .. import __version__

    return __version__


class Recorder:
    """Records one mission into the MCAP file at ``path`` (use ``with``, or :meth:`open` and :meth:`close`)."""

    def __init__(
        self, path: str | Path, *, mission: str = "", chunk_bytes: int = 256 * 1024, flush_s: float = 2.0
    ) -> None:
        self.path = Path(path)
        self.mission = mission
        self.chunk_bytes = chunk_bytes
        self.flush_s = flush_s
        self.counts: dict[str, int] = {}  # messages written, by topic
        self.late = 0  # writes refused because the recorder was closed
        self.refused = 0  # messages of a type whose fields clash with the recording's own
        self._stream: IO[bytes] | None = None
        self._writer: Writer | None = None
        self._channels: dict[str, int] = {}
        self._encoder = msgspec.json.Encoder()
        self._last_flush = 0.0

    # -- lifecycle ----------------------------------------------------------------------------

    def open(self) -> Recorder:
        """Create the file and write the header; :class:`~bite.errors.RecordError` if it cannot."""
        if self._writer is not None:
            return self
        try:
            self._stream = self.path.open("wb")
        except OSError as exc:
            raise RecordError(f"cannot write the recording {self.path}: {exc.strerror or exc}") from None
        self._writer = Writer(self._stream, chunk_size=self.chunk_bytes, compression=CompressionType.ZSTD)
        self._writer.start(profile=PROFILE, library=f"bite {_version()}")
        self._writer.add_metadata("bite", {"mission": self.mission, "version": _version()})
        self._last_flush = time.monotonic()
        return self

    def close(self) -> None:
        """Write the summary and close the file (idempotent)."""
        writer, self._writer = self._writer, None
        stream, self._stream = self._stream, None
        try:
            if writer is not None:
                writer.finish()  # type: ignore[no-untyped-call]
        finally:
            if stream is not None:
                stream.close()
        if writer is not None:
            _log.info("recording_closed", path=str(self.path), messages=sum(self.counts.values()))

    def flush(self) -> None:
        """Write out the chunk in progress."""
        if self._writer is not None:
            self._writer.flush()  # type: ignore[no-untyped-call]
        self._last_flush = time.monotonic()

    def __enter__(self) -> Recorder:
        return self.open()

    def __exit__(self, *exc: object) -> None:
        self.close()

    async def __aenter__(self) -> Recorder:
        return self.open()

    async def __aexit__(self, *exc: object) -> None:
        self.close()

    @property
    def closed(self) -> bool:
        """True when nothing more can be written."""
        return self._writer is None

    # -- writing ------------------------------------------------------------------------------

    def write(self, event: Event) -> None:
        """Record one event (and the pose of a state that has one)."""
        ns = _ns(event.t)
        msg = event.message
        if msg is None:
            body = {"key": event.key, "robot": event.robot, "event": event.kind}
            self._put(MEMBERSHIP, "bite.Membership", membership_schema, self._encoder.encode(body), ns)
            return
        head = self._encoder.encode({"key": event.key, "robot": event.robot})
        data = head[:-1] + b"," + self._encoder.encode(msg)[1:]
        t = type(msg)
        self._put(event_topic(event), f"bite.{tag_of(t)}", lambda: message_schema(t), data, ns)
        if isinstance(msg, RobotState) and len(msg.pose) == 3 and all(math.isfinite(v) for v in msg.pose):
            x, y, heading = msg.pose
            pose = {"robot": event.robot, "x": x, "y": y, "heading": heading}
            self._put(POSE, "bite.Pose", pose_schema, self._encoder.encode(pose), ns)

    def fact(self, robot: str, name: str, value: FactValue, t: float | None = None) -> None:
        """Record that fact ``name`` of ``robot``'s world model is now ``value`` (at ``t``, default now)."""
        body = fact_body(robot, name, value)
        self._put(FACT, "bite.Fact", fact_schema, self._encoder.encode(body), _ns(time.time() if t is None else t))

    def _put(self, topic: str, schema: str, make_schema: Callable[[], dict[str, Any]], data: bytes, ns: int) -> None:
        writer = self._writer
        if writer is None:
            self.late += 1
            return
        channel = self._channels.get(topic)
        if channel is None:
            try:
                doc = make_schema()
            except RecordError as exc:  # a message type that cannot be recorded: say so once, go on
                _log.warning("recording_refused_type", topic=topic, reason=str(exc))
                channel = self._channels[topic] = _REFUSED
            else:
                schema_id = writer.register_schema(schema, "jsonschema", json.dumps(doc).encode())
                channel = self._channels[topic] = writer.register_channel(topic, "json", schema_id)
        if channel == _REFUSED:
            self.refused += 1
            return
        n = self.counts.get(topic, 0)
        writer.add_message(channel, log_time=ns, data=data, publish_time=ns, sequence=n)
        self.counts[topic] = n + 1

    # -- feeding ------------------------------------------------------------------------------

    async def record(self, events: AsyncIterator[Event]) -> None:
        """Write every event of ``events`` until it ends or this is cancelled (the file stays open)."""
        async for event in events:
            self.write(event)
            if time.monotonic() - self._last_flush >= self.flush_s:
                self.flush()

    async def record_tap(self, config: BusConfig, *, ready: asyncio.Event | None = None) -> None:
        """Open a :class:`~bite.bus.Tap` on this recorder's mission and record it until cancelled.

        ``ready`` is set once the tap is subscribed (start the agents after it, to miss nothing).
        When cancelled, the tap is closed and what it had received but not yet yielded is written.
        """
        async with Tap(self.mission, config) as tap:
            if ready is not None:
                ready.set()
            try:
                await self.record(tap.events())
            finally:
                await tap.close()  # joins the bridges: whatever arrived is in the tap now
                for event in tap.drain():
                    self.write(event)
                if tap.overflow or tap.malformed:
                    _log.warning("recording_lost_events", overflow=tap.overflow, malformed=tap.malformed)


async def record(events: AsyncIterator[Event], path: str | Path, *, mission: str = "") -> Recorder:
    """Record ``events`` into a new MCAP file at ``path`` until they end or this is cancelled.

    The file is closed (summary and index written) either way; returns the closed recorder.
    """
    rec = Recorder(path, mission=mission).open()
    try:
        await rec.record(events)
    finally:
        rec.close()
    return rec


def _ns(t: float) -> int:
    return max(0, round(t * 1e9))
