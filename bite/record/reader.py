"""Reading a bite recording back: the events as the Tap saw them, the fact changes, a paced replay.

The file is read front to back in one pass (constant memory), in the order it was written, which
is the order the events arrived in. A file whose writer was killed has no summary and may end in
a torn chunk: everything up to the last complete chunk is read and :attr:`Recording.truncated`
tells. A protocol message of a type this process does not know (a user's protocol whose module
was not imported: load its spec first, as the agents do) is counted by sender and tag in
:attr:`Recording.undecoded`; anything else that does not decode, in :attr:`Recording.skipped`.
"""

from __future__ import annotations

import asyncio
import math
import struct
from collections.abc import AsyncIterator, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

import msgspec
from mcap.exceptions import InvalidMagic, McapError
from mcap.records import Channel, DataEnd, Header, Message, Metadata
from mcap.stream_reader import StreamReader

from ..bus import Event, declared
from ..bus import Message as WireMessage
from ..errors import RecordError
from .channels import FACT, MEMBERSHIP, POSE, PROTOCOL, Envelope, fact_value
from .recorder import PROFILE

__all__ = ["FactChange", "Recording", "is_complete", "read_events", "replay_events"]

FactValue = float | int | bool | str


@dataclass(frozen=True, slots=True)
class FactChange:
    """A local fact change a robot's agent reported to the recorder."""

    t: float
    robot: str
    name: str
    value: FactValue


class _Fact(msgspec.Struct, frozen=True):
    robot: str
    name: str
    value: float = 0.0
    text: str = ""
    kind: str = "string"


class Recording:
    """One recording on disk (use ``with``); iterate :meth:`events` or :meth:`facts`."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.mission = ""
        self.version = ""
        self.skipped = 0
        self.undecoded: dict[str, dict[str, int]] = {}  # robot -> protocol message tag -> count
        self.truncated = False
        self._stream: IO[bytes] | None = None
        from ..interactions import load_builtins

        load_builtins()  # registers every built-in protocol's message types

        types = tuple(declared().values())
        union: Any = types[0]
        for t in types[1:]:
            union = union | t
        self._decode_message = msgspec.json.Decoder(union).decode
        self._decode_envelope = msgspec.json.Decoder(Envelope).decode
        self._decode_fact = msgspec.json.Decoder(_Fact).decode

    def __enter__(self) -> Recording:
        self._read_metadata()
        return self

    def __exit__(self, *exc: object) -> None:
        pass

    def _open(self) -> IO[bytes]:
        try:
            return self.path.open("rb")
        except OSError as exc:
            raise RecordError(f"cannot read the recording {self.path}: {exc.strerror or exc}") from None

    def _records(self) -> Iterator[Any]:
        """Every record up to the end of the data section (or the last one that is whole)."""
        with self._open() as stream:
            try:
                for rec in StreamReader(stream).records:
                    if isinstance(rec, DataEnd):
                        return
                    yield rec
            except InvalidMagic:
                raise RecordError(f"{self.path} is not an MCAP file") from None
            except (McapError, EOFError, ValueError, OSError, struct.error):
                self.truncated = True

    def _read_metadata(self) -> None:
        header = False
        for rec in self._records():
            if isinstance(rec, Header):
                header = True
                if rec.profile != PROFILE:
                    raise RecordError(f"{self.path} is an MCAP file but not a bite recording (profile {rec.profile!r})")
            elif isinstance(rec, Metadata) and rec.name == "bite":
                self.mission = rec.metadata.get("mission", "")
                self.version = rec.metadata.get("version", "")
                break
            elif isinstance(rec, Message):
                break
        if not header:
            raise RecordError(f"{self.path} is not an MCAP file (no header)")
        self.truncated = False

    def _messages(self, wanted: frozenset[str] | None, skip: frozenset[str]) -> Iterator[tuple[str, Message]]:
        channels: dict[int, Channel] = {}
        for rec in self._records():
            if isinstance(rec, Channel):
                channels[rec.id] = rec
            elif isinstance(rec, Message):
                ch = channels.get(rec.channel_id)
                if ch is None:
                    continue
                if (wanted is None or ch.topic in wanted) and ch.topic not in skip:
                    yield ch.topic, rec

    def events(self) -> Iterator[Event]:
        """The recorded events (messages and membership), in arrival order, decoded as on the wire."""
        for topic, rec in self._messages(None, frozenset({POSE, FACT})):
            t = rec.log_time / 1e9
            try:
                env = self._decode_envelope(rec.data)
                if topic == MEMBERSHIP:
                    yield Event(t, env.key, "joined" if env.event == "joined" else "left", env.robot)
                    continue
            except msgspec.DecodeError:
                self.skipped += 1
                continue
            try:
                msg: WireMessage = self._decode_message(rec.data)
            except msgspec.DecodeError:
                if topic.startswith(PROTOCOL):  # a protocol's message this process has no class for
                    tags = self.undecoded.setdefault(env.robot, {})
                    tag = topic.removeprefix(PROTOCOL)
                    tags[tag] = tags.get(tag, 0) + 1
                else:
                    self.skipped += 1
                continue
            yield Event(t, env.key, "message", env.robot, msg)

    def facts(self) -> Iterator[FactChange]:
        """The local fact changes, in the order they were recorded."""
        for _topic, rec in self._messages(frozenset({FACT}), frozenset()):
            try:
                f = self._decode_fact(rec.data)
            except msgspec.DecodeError:
                self.skipped += 1
                continue
            try:
                value = fact_value(f.kind, f.value, f.text)
            except ValueError:
                self.skipped += 1
                continue
            yield FactChange(rec.log_time / 1e9, f.robot, f.name, value)


def is_complete(path: str | Path) -> bool:
    """True when the recording at ``path`` was closed in order (its data section ends, its summary
    follows); False for a file whose writer stopped midway, or that is no recording."""
    try:
        with Path(path).open("rb") as stream:
            return any(isinstance(rec, DataEnd) for rec in StreamReader(stream).records)
    except (McapError, EOFError, ValueError, OSError, struct.error):
        return False


def read_events(path: str | Path) -> Iterator[Event]:
    """The events of the recording at ``path``; :class:`~bite.errors.RecordError` if it is not one."""
    with Recording(path) as rec:
        yield from rec.events()


async def replay_events(path: str | Path, speed: float = 1.0) -> AsyncIterator[Event]:
    """The recording's events paced as they were recorded, ``speed`` times faster (``math.inf``: at once).

    Each event keeps its recorded time ``t``; only the delivery is paced.
    """
    if not speed > 0:
        raise ValueError(f"speed must be positive, not {speed}")
    loop = asyncio.get_running_loop()
    origin: tuple[float, float] | None = None
    with Recording(path) as rec:
        for ev in rec.events():
            if origin is None:
                origin = (ev.t, loop.time())
            if math.isfinite(speed):
                delay = origin[1] + (ev.t - origin[0]) / speed - loop.time()
                if delay > 0:
                    await asyncio.sleep(delay)
            yield ev
