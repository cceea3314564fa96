"""What the buses of one hub share: a key parsed once, a payload decoded once, for every member.

A message between the members of a :class:`~bite.bus.hub.Hub` reaches each of them as the same
key string and the same ``bytes`` object; each bus still runs its own dispatch (counters, pending,
dedupe, rounds), but the parse and the decode behind it are remembered for the next member. Both
memos are bounded (the oldest entry goes first) and used on the event loop only. Only what decodes
is remembered: a malformed payload raises for each member, as it would with a codec of its own.
Sharing a decoded message is safe: messages are frozen structs.
"""

from __future__ import annotations

import functools

from .keyexpr import Keys, TeamKey
from .messages import MAX_MESSAGE_BYTES, Codec, Message

__all__ = ["MEMO", "SharedCodec", "SharedKeys"]

MEMO = 4096  # keys parsed and payloads decoded, remembered for the next member (oldest forgotten first)


class SharedKeys(Keys):
    """The keys of one mission for every member of a hub: each team key is parsed once."""

    @functools.cached_property
    def _parsed(self) -> dict[str, TeamKey | None]:
        return {}

    def parse_team(self, key: str) -> TeamKey | None:
        """As :meth:`Keys.parse_team`, remembered for the other members that get the same key."""
        memo = self._parsed
        try:
            return memo[key]
        except KeyError:
            pass
        if len(memo) >= MEMO:
            del memo[next(iter(memo))]
        parsed = memo[key] = super().parse_team(key)
        return parsed


class SharedCodec(Codec):
    """One codec for every member of a hub: a payload handed to 49 members is decoded once (on the
    loop). Only what decodes is remembered: a malformed payload raises for each member, as before."""

    def __init__(self, max_bytes: int = MAX_MESSAGE_BYTES) -> None:
        super().__init__(max_bytes)
        self._decoded: dict[bytes, Message] = {}

    def decode(self, data: bytes) -> Message:
        """As :meth:`Codec.decode`, remembered for the other members that get the same payload."""
        memo = self._decoded
        msg = memo.get(data)
        if msg is None:
            msg = super().decode(data)
            if len(memo) >= MEMO:
                del memo[next(iter(memo))]
            memo[data] = msg
        return msg
