"""One robot id, one agent: a claim token per session, watched for the whole mission.

Beside its membership token (``alive/<robot>``, which zenoh aggregates: two sessions holding it
look like one), every agent declares a *claim* ``alive/<robot>/<mark>`` whose mark is the time it
joined (milliseconds, fixed width) and its session id, and subscribes to every claim on its own
robot id. When two agents claim the same robot, both see both marks; the later mark (the session
id breaks a tie) loses, whatever the order the claims arrive in, even when both start in the same
millisecond, and its agent stops with :class:`~bite.errors.DuplicateRobotError` (exit 2). The
earlier one goes on undisturbed: the membership token stays declared while one of them holds it.
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Callable
from typing import Any

import zenoh

from .bridge import Received, Relay, direct
from .keyexpr import Keys

__all__ = ["Claim"]


class Claim:
    """This session's claim to be ``robot``; ``on_conflict(mark)`` fires once if an earlier claim exists."""

    def __init__(
        self,
        session: zenoh.Session,
        keys: Keys,
        robot: str,
        loop: asyncio.AbstractEventLoop,
        on_conflict: Callable[[str], None],
    ) -> None:
        self.mark = f"{time.time_ns() // 1_000_000:013d}-{session.info.zid()}"
        self.others: set[str] = set()
        self.lost_to: str | None = None
        self._on_conflict = on_conflict
        self._closed = False
        self._sub: Any = session.liveliness().declare_subscriber(
            keys.claims(robot), direct(Relay(loop, self._on_claims)), history=True
        )
        self._token: Any = session.liveliness().declare_token(keys.claim(robot, self.mark))

    def _on_claims(self, batch: list[Received]) -> None:
        if self._closed:
            return  # handed over after close
        for key, _payload, deleted, _ in batch:
            mark = key.rsplit("/", 1)[-1]
            if mark == self.mark:
                continue
            (self.others.discard if deleted else self.others.add)(mark)
        earlier = min(self.others, default=None)
        if earlier is not None and earlier < self.mark and self.lost_to is None:
            self.lost_to = earlier
            self._on_conflict(earlier)

    def close(self) -> None:
        """Withdraw the claim and stop watching (idempotent)."""
        self._closed = True
        for entity in (self._token, self._sub):
            try:
                entity.undeclare()
            except zenoh.ZError:
                pass
