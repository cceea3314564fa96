"""A Zenoh router run from Python (``bite router``, and the embedded default of ``bite run``).

A router may also connect to other routers (``connect``): one router per site, linked to the
others, makes a mesh that carries one team across sites. Zenoh routes between linked routers by
itself (link state), forwarding over each link only what a subscriber behind it declared, and a
router keeps retrying a link whose far end is not up yet, so the routers of a mesh may start in
any order.
"""

from __future__ import annotations

import asyncio
import json
from typing import Any

import zenoh

from .session import BusConfig, close_session, free_port, open_session

__all__ = ["Router"]


class Router:
    """A router session listening on ``listen`` (a free loopback port by default), linked to the
    routers at ``connect`` (which replace those a config file names)."""

    def __init__(
        self, listen: tuple[str, ...] = (), config_file: str | None = None, connect: tuple[str, ...] = ()
    ) -> None:
        if not listen and not config_file:
            listen = (f"tcp/127.0.0.1:{free_port()}",)
        self.config = BusConfig(mode="router", listen=listen, connect=connect, config_file=config_file)
        self._session: Any = None

    @property
    def endpoints(self) -> tuple[str, ...]:
        """Where clients connect (read from the config file when it gives them)."""
        if self.config.listen or not self.config.config_file:
            return self.config.listen
        try:
            value = json.loads(zenoh.Config.from_file(self.config.config_file).get_json("listen/endpoints"))
        except (zenoh.ZError, ValueError):
            return ()
        return tuple(value) if isinstance(value, list) else ()

    def open(self) -> Router:
        """Start routing (blocking)."""
        self._session = open_session(self.config)
        return self

    def close(self) -> None:
        """Stop routing."""
        if self._session is not None:
            close_session(self._session)
            self._session = None

    async def __aenter__(self) -> Router:
        await asyncio.to_thread(self.open)
        return self

    async def __aexit__(self, *exc: object) -> None:
        await asyncio.to_thread(self.close)

    def __enter__(self) -> Router:
        return self.open()

    def __exit__(self, *exc: object) -> None:
        self.close()
