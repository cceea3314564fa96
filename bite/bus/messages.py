"""Wire messages: frozen, tagged msgspec structs, encoded as MessagePack, decoded strictly.

Every message derives :class:`Message` (it carries the sender and, for protocol traffic, the
decision instance and the sender's epoch). Protocols declare their own message types in their own
modules and :func:`register` them; the :class:`Codec` builds one decoder for the union of all
registered types and rebuilds it only when the set changes. A payload larger than the cap, or one
that does not decode to a registered type, raises :class:`~bite.errors.WireError`; callers count,
log and drop it.
"""

from __future__ import annotations

import msgspec

from ..errors import WireError

__all__ = [
    "MAX_MESSAGE_BYTES",
    "Codec",
    "DecisionRecord",
    "Inform",
    "Message",
    "RobotState",
    "Stats",
    "register",
    "registered",
]

MAX_MESSAGE_BYTES = 64 * 1024

FactValue = float | int | bool | str


class Message(msgspec.Struct, frozen=True, kw_only=True, tag_field="t", forbid_unknown_fields=False):
    """Base of every wire message."""

    sender: str
    instance: str = ""
    epoch: int = 0


class Inform(Message, frozen=True, kw_only=True, tag="inform"):
    """Facts a robot shares with a subteam (Algorithm 2), and why."""

    facts: dict[str, FactValue]
    behavior: str = ""
    reason: str = ""  # "until" | "when"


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
    dropped: int = 0
    by_kind: dict[str, int] = {}
    extras: dict[str, float] = {}  # reported facts (name.mean, name.max) and robot adapter figures


class RobotState(Message, frozen=True, kw_only=True, tag="state"):
    """A robot's stack and status, published for monitors."""

    status: str  # joining | running | done | failed | stopped
    stack: list[str] = []
    interaction: str = ""
    pose: list[float] = []
    error: str = ""
    stats: Stats | None = None
    seq: int = 0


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


_registry: dict[str, type[Message]] = {}


def register(*types: type[Message]) -> None:
    """Make message types decodable (protocol modules call this at import)."""
    for t in types:
        tag = t.__struct_config__.tag
        if not isinstance(tag, str):
            raise TypeError(f"{t.__name__} has no string tag")
        other = _registry.get(tag)
        if other is not None and other is not t:
            raise TypeError(f"tag {tag!r} is used by {other.__name__} and {t.__name__}")
        _registry[tag] = t


def registered() -> tuple[type[Message], ...]:
    """Every message type registered so far (to build decoders for other encodings)."""
    return tuple(_registry.values())


register(Inform, RobotState, DecisionRecord)


class Codec:
    """Encoder and strict decoder over every registered message type."""

    def __init__(self, max_bytes: int = MAX_MESSAGE_BYTES) -> None:
        self.max_bytes = max_bytes
        self._encoder = msgspec.msgpack.Encoder()
        self._decoder: msgspec.msgpack.Decoder[Message] | None = None
        self._known: frozenset[str] = frozenset()

    def encode(self, message: Message) -> bytes:
        """The message's bytes."""
        return self._encoder.encode(message)

    def decode(self, data: bytes) -> Message:
        """A registered message; :class:`WireError` on anything else (too big, malformed)."""
        if len(data) > self.max_bytes:
            raise WireError(f"message of {len(data)} bytes exceeds the cap of {self.max_bytes}")
        if self._decoder is None or self._known != frozenset(_registry):
            types = tuple(_registry.values())
            union = types[0] if len(types) == 1 else _union(types)
            self._decoder = msgspec.msgpack.Decoder(union)
            self._known = frozenset(_registry)
        try:
            return self._decoder.decode(data)
        except msgspec.DecodeError as exc:
            raise WireError(f"malformed message: {exc}") from None


def _union(types: tuple[type[Message], ...]):  # type: ignore[no-untyped-def]
    from functools import reduce
    from operator import or_

    return reduce(or_, types)
