"""Wire messages: frozen, tagged msgspec structs, encoded as MessagePack, decoded strictly.

Every message derives :class:`Message` (it carries the sender and, for protocol traffic, the
decision instance). Protocols declare their own message types in their own
modules; declaring the class registers it (``Message``'s metaclass records each subclass by its
tag as the class is created, so no message type can be forgotten), and a second class with a tag
already taken raises :class:`~bite.errors.ProtocolError` at once. The :class:`Codec` builds one
decoder for the union of all declared types and rebuilds it only when a type was declared since.
A payload larger than the cap, or one that does not decode to a declared type, raises
:class:`~bite.errors.WireError`; callers count, log and drop it.
"""

from __future__ import annotations

from typing import Any

import msgspec

from ..errors import ProtocolError, WireError

__all__ = [
    "MAX_MESSAGE_BYTES",
    "AlarmAck",
    "AlarmMessage",
    "Codec",
    "Commits",
    "DecisionRecord",
    "Inform",
    "Message",
    "Preemption",
    "RobotState",
    "Stats",
    "declared",
]

MAX_MESSAGE_BYTES = 64 * 1024

FactValue = float | int | bool | str


_registry: dict[str, type[Message]] = {}
_generation = 0  # bumped on each declaration, so codecs know when to rebuild their decoder


class _Declared(msgspec.StructMeta):
    """Registers every subclass of :class:`Message` by its tag as the class is created.

    (``__init_subclass__`` runs before msgspec has settled the class's tag, hence a metaclass.)
    """

    def __new__(mcls, name: str, bases: tuple[type, ...], namespace: dict[str, Any], **config: Any) -> Any:
        cls = super().__new__(mcls, name, bases, namespace, **config)
        if any(isinstance(b, _Declared) for b in bases):
            _declare(cls)
        return cls


def _declare(cls: Any) -> None:
    global _generation
    tag = cls.__struct_config__.tag
    if not isinstance(tag, str):
        raise ProtocolError(f"message class {cls.__qualname__} needs a string tag (tag=...)")
    other = _registry.get(tag)
    if other is not None and (other.__module__, other.__qualname__) != (cls.__module__, cls.__qualname__):
        raise ProtocolError(
            f"message tag {tag!r} is declared twice: by {other.__module__}.{other.__qualname__} "
            f"and by {cls.__module__}.{cls.__qualname__} (each message class needs its own tag)"
        )
    _registry[tag] = cls  # the same class declared again (its module re-imported) replaces the old one
    _generation += 1


def declared() -> dict[str, type[Message]]:
    """Every declared message class, by tag."""
    return dict(_registry)


class Message(
    msgspec.Struct, metaclass=_Declared, frozen=True, kw_only=True, tag_field="t", forbid_unknown_fields=False
):
    """Base of every wire message; declaring a subclass makes it decodable (no registration)."""

    sender: str
    instance: str = ""


class Inform(Message, frozen=True, kw_only=True, tag="inform"):
    """Facts a robot shares with a subteam (Algorithm 2), and why."""

    facts: dict[str, FactValue]
    behavior: str = ""
    reason: str = ""  # "until" | "when"


class AlarmMessage(Message, frozen=True, kw_only=True, tag="alarm"):
    """An interrupt of one entry of a team behavior, sent once by the robot that detected it to
    the behavior's subteam (``instance`` is ``<path>~interrupt``, ``epoch`` which entry)."""

    path: list[str]
    epoch: int
    rule: int = 0
    handler: str
    resume: str = "next"  # next | restart | abort
    cause: str
    detected_at: float  # wall-clock seconds (time.time()) at the detector
    members: list[str] = []  # the interrupted behavior's subteam, as the detector knew it


class AlarmAck(AlarmMessage, frozen=True, kw_only=True, tag="alarm_ack"):
    """A member switched on an alarm. Sent to the whole subteam with the alarm's content, so it
    also tells a member that missed the alarm (the detector died, a copy sent again after a heal)."""


class Preemption(msgspec.Struct, frozen=True, kw_only=True):
    """One interrupt as one robot lived it (times: wall-clock epoch seconds, so robots compare)."""

    behavior: str
    handler: str
    cause_robot: str
    detected_at: float
    switched_at: float
    members: list[str] = []  # who was to switch (the alarm's subteam)
    heard_at: float = 0.0  # when the alarm reached this robot's event loop (the detector: detected_at)


class Stats(msgspec.Struct, frozen=True, kw_only=True):
    """What one agent measured over its mission."""

    task_s: float = 0.0
    decide_s: float = 0.0
    allocate_s: float = 0.0
    terminate_s: float = 0.0
    decisions: int = 0
    fallbacks: int = 0
    messages: int = 0
    bytes: int = 0
    received: int = 0  # team messages (decisions, informs) this agent's bus received and decoded
    received_states: int = 0  # teammates' robot states it received
    received_commits: int = 0  # teammates' Commits meant for it (from the one before it in each ring)
    cpu_s: float = 0.0  # CPU seconds of the mission (in-process agents: an even share, see Telemetry)
    dropped: int = 0
    by_kind: dict[str, int] = {}
    rejected: dict[str, int] = {}  # protocol messages dropped by a decision, by "tag: why"
    commits: dict[str, str] = {}  # what this robot committed, by decision instance
    splits: list[str] = []  # instances where a teammate committed otherwise, as this robot saw
    extras: dict[str, float] = {}  # reported facts (name.mean, name.max) and robot adapter figures
    preemptions: list[Preemption] = []  # interrupts this robot switched on, in order
    unacked: list[str] = []  # "behavior: robot" for each member that did not ack this robot's alarm in time


class RobotState(Message, frozen=True, kw_only=True, tag="state"):
    """A robot's stack and status, published for monitors."""

    status: str  # joining | running | done | failed | stopped
    stack: list[str] = []
    interaction: str = ""
    pose: list[float] = []
    error: str = ""
    stats: Stats | None = None
    seq: int = 0
    recent: dict[str, str] = {}  # the robot's latest commits (instance -> result), for split detection
    dropped: list[str] = []  # teammates this robot gave up on (lost before done): a resumed one stops


class DecisionRecord(Message, frozen=True, kw_only=True, tag="decision"):
    """What one robot committed for one decision instance, published for monitors and checkers.

    ``result`` is the committed result as text: the chosen behavior (decide), ``robot=child``
    pairs sorted by robot (allocate), or the next child / ``-`` (terminate). ``outcome`` is
    ``ok`` or the reason the protocol's fallback ran; ``fallback`` is then True and ``result``
    is what the fallback chose.
    """

    point: str  # the behavior whose point this is
    kind: str  # decide | allocate | terminate
    protocol: str
    subteam: str
    members: list[str] = []
    result: str = ""
    outcome: str = "ok"
    fallback: bool = False
    started: float = 0.0  # wall-clock seconds (time.time()) when the instance opened
    ms: float = 0.0


class Commits(Message, frozen=True, kw_only=True, tag="commits"):
    """What a robot committed lately (instance -> result), for the member after it in the ring
    of each of those instances' members, which compares them with its own commits (split
    detection; several decisions' commits go in one message)."""

    commits: dict[str, str]


class Codec:
    """Encoder and strict decoder over every declared message type."""

    def __init__(self, max_bytes: int = MAX_MESSAGE_BYTES) -> None:
        self.max_bytes = max_bytes
        self._encoder = msgspec.msgpack.Encoder()
        self._decoder: msgspec.msgpack.Decoder[Message] | None = None
        self._generation = -1

    def encode(self, message: Message) -> bytes:
        """The message's bytes."""
        return self._encoder.encode(message)

    def decode(self, data: bytes) -> Message:
        """A declared message; :class:`WireError` on anything else (too big, malformed)."""
        if len(data) > self.max_bytes:
            raise WireError(f"message of {len(data)} bytes exceeds the cap of {self.max_bytes}")
        if self._decoder is None or self._generation != _generation:
            types = tuple(_registry.values())
            union = types[0] if len(types) == 1 else _union(types)
            self._decoder = msgspec.msgpack.Decoder(union)
            self._generation = _generation
        try:
            return self._decoder.decode(data)
        except msgspec.DecodeError as exc:
            raise WireError(f"malformed message: {exc}") from None


def _union(types: tuple[type[Message], ...]):  # type: ignore[no-untyped-def]
    from functools import reduce
    from operator import or_

    return reduce(or_, types)
