"""A raw Zenoh client that obeys none of the bus's rules: for fault injection only.

:class:`RogueClient` puts arbitrary bytes on arbitrary keys, declares liveliness tokens under any
robot's key and watches keys with a plain callback. ``bite chaos`` builds its forger on it to test
that agents survive (and, in lab mode, that the router refuses) what a stranger on the network can
send. Nothing in an agent uses it.
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable
from typing import Any

import zenoh

from .session import BusConfig, close_session, open_session

__all__ = ["RogueClient"]


class RogueClient:
    """A client session with raw put, token and watch (use ``async with``)."""

    def __init__(self, config: BusConfig) -> None:
        self.config = config
        self._session: zenoh.Session | None = None
        self._handles: list[Any] = []
        self._tokens: list[Any] = []

    async def __aenter__(self) -> RogueClient:
        self._session = await asyncio.to_thread(open_session, self.config)
        return self

    async def __aexit__(self, *exc: object) -> None:
        self.withdraw_tokens()
        for h in self._handles:
            _undeclare(h)
        self._handles = []
        if self._session is not None:
            session, self._session = self._session, None
            await asyncio.to_thread(close_session, session)

    def watch(self, key_expr: str, on_key: Callable[[str], None]) -> None:
        """Call ``on_key(key)`` (on zenoh's thread) for every sample under ``key_expr``."""
        if self._session is not None:
            self._handles.append(self._session.declare_subscriber(key_expr, lambda s: on_key(str(s.key_expr))))

    def watch_samples(self, key_expr: str, on_sample: Callable[[str, bytes], None]) -> None:
        """Call ``on_sample(key, payload)`` (on zenoh's thread) for every sample under ``key_expr``."""
        if self._session is not None:
            self._handles.append(
                self._session.declare_subscriber(
                    key_expr, lambda s: on_sample(str(s.key_expr), bytes(s.payload.to_bytes()))
                )
            )

    def watch_tokens(self, key_expr: str, on_token: Callable[[str, bool], None]) -> None:
        """Call ``on_token(key, alive)`` (on zenoh's thread) as liveliness tokens under ``key_expr`` come and go."""
        if self._session is not None:
            self._handles.append(
                self._session.liveliness().declare_subscriber(
                    key_expr, lambda s: on_token(str(s.key_expr), s.kind == zenoh.SampleKind.PUT)
                )
            )

    def put(self, key: str, data: bytes) -> bool:
        """Put ``data`` on ``key``; False if zenoh refused it."""
        if self._session is None:
            return False
        try:
            self._session.put(key, data)
        except zenoh.ZError:
            return False
        return True

    def token(self, key: str) -> bool:
        """Declare a liveliness token on ``key`` (held until :meth:`withdraw_tokens`)."""
        if self._session is None:
            return False
        try:
            self._tokens.append(self._session.liveliness().declare_token(key))
        except zenoh.ZError:
            return False
        return True

    def withdraw_tokens(self) -> None:
        """Undeclare every token this client declared."""
        for t in self._tokens:
            _undeclare(t)
        self._tokens = []


def _undeclare(handle: Any) -> None:
    try:
        handle.undeclare()
    except zenoh.ZError:
        pass
