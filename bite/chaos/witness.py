"""The witness: a listener on the router that counts which forged messages got through to the team.

Every forged payload a :class:`~bite.chaos.forge.Forger` sends is unique (its protocol messages
carry a marker field that decoders ignore, its garbage a counter), and the forger registers its
digest before sending it. The :class:`Witness` subscribes to the whole mission, as a monitor does
(in lab mode with the operator's certificate, whose ACL rule lets it hear every key), and counts
each arriving payload whose digest a forger registered, by the forger and class it was sent as.
A forged message the router let through reaches the witness; one the ACL denied never does, so
``sent - reached`` is what the router refused, by class, and is shown in the chaos table.

Liveliness tokens: a forger's stranger token (robot id ``zz-<forger name>``) that gets through is
counted as ``<forger>:stranger_token``. A token forged under a real robot's id cannot be told from
that robot's own, so ``victim_token`` is never counted here (:data:`UNWITNESSED`): its effect is
judged by the run's outcome (a robot the team saw leave while it ran).
"""

from __future__ import annotations

import hashlib
import threading

from ..bus import BusConfig
from ..bus.keyexpr import Keys
from ..bus.rogue import RogueClient

__all__ = ["UNWITNESSED", "Witness", "digest"]

UNWITNESSED = ("victim_token",)  # forged classes the witness cannot tell from the real thing


def digest(data: bytes) -> bytes:
    """The key a forged payload is registered under."""
    return hashlib.blake2b(data, digest_size=12).digest()


class Witness:
    """Counts forged payloads that arrive under ``mission`` (use ``async with``)."""

    def __init__(self, mission: str, config: BusConfig) -> None:
        self.keys = Keys(mission)
        self.client = RogueClient(config)
        self.reached: dict[str, int] = {}  # "<forger>:<class>" -> arrivals
        self._forged: dict[bytes, str] = {}
        self._lock = threading.Lock()

    def register(self, data: bytes, what: str) -> None:
        """``data`` is about to be sent by a forger as ``what`` (``<forger>:<class>``)."""
        with self._lock:
            self._forged[digest(data)] = what

    async def __aenter__(self) -> Witness:
        await self.client.__aenter__()
        self.client.watch_samples(self.keys.mission_all(), self._on_sample)
        self.client.watch_tokens(self.keys.alive_all(), self._on_token)
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.client.__aexit__(*exc)

    def _on_sample(self, _key: str, payload: bytes) -> None:  # zenoh's thread
        d = digest(payload)
        with self._lock:
            what = self._forged.get(d)
            if what is not None:
                self.reached[what] = self.reached.get(what, 0) + 1

    def _on_token(self, key: str, alive: bool) -> None:  # zenoh's thread
        robot = self.keys.robot_of(key) or ""
        if alive and robot.startswith("zz-"):
            what = f"{robot[3:]}:stranger_token"
            with self._lock:
                self.reached[what] = self.reached.get(what, 0) + 1
