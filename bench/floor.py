"""The transport's floor: each protocol's message pattern written directly on zenoh, without bite.

It runs inside every agent process of the separate-process benchmark, on the bus's own zenoh
session, so a protocol and its floor share the process, the connection to the router and the
machine's load, and are measured interleaved. Members answer from zenoh's callback threads;
nothing here touches asyncio but the hand-off "this member is done with iteration k".

- ``a2a``, the pattern of SF8 (and SF3, SF6): every member puts one vote to all, and is done
  when it holds every member's vote, its own included (as bite counts it): N puts, N(N - 1)
  receptions.
- ``call``, the pattern of S1 and S2: the caller puts a call to all, every other member answers
  to the caller's own key, the caller holding every answer puts the result to all, and a member
  is done on the result: N + 1 puts, 3N - 3 receptions.

As in bite, a member's own messages are not delivered back to it through zenoh (it puts them
for the others only, ``allowed_destination=REMOTE``) but counted on the spot.

Payloads are as long as bite's messages of the same role (about 60-90 bytes), sent reliably at
high priority, as bite sends its protocol messages.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Sequence
from typing import Any

import zenoh

__all__ = ["PATTERNS", "Floor"]

PATTERNS = ("a2a", "call")
_PAYLOAD = b"x" * 72


class Floor:
    """The floor patterns of one member; ``on_done(pattern, k, t)`` is called on a zenoh thread."""

    def __init__(
        self,
        session: zenoh.Session,
        root: str,
        me: str,
        members: Sequence[str],
        caller: str,
        on_done: Callable[[str, int, float], None],
    ) -> None:
        self._s = session
        self._root = f"{root}/floor"
        self._me = me
        self._n = len(members)
        self._caller = caller
        self._on_done = on_done
        self._lock = threading.Lock()
        self._votes: dict[int, int] = {}
        self._ballots: dict[int, int] = {}
        self.received = {"a2a": 0, "call": 0}  # samples received, by pattern
        r = self._root
        self._subs: list[Any] = [
            session.declare_subscriber(f"{r}/a2a/*/*", self._on_vote),
            session.declare_subscriber(f"{r}/call/*", self._on_call),
            session.declare_subscriber(f"{r}/result/*", self._on_result),
        ]
        if me == caller:
            self._subs.append(session.declare_subscriber(f"{r}/to/{me}/*/*", self._on_ballot))

    def _put(self, key: str) -> None:
        self._s.put(
            key,
            _PAYLOAD,
            priority=zenoh.Priority.DATA_HIGH,
            congestion_control=zenoh.CongestionControl.BLOCK,
            allowed_destination=zenoh.Locality.REMOTE,
        )

    def start(self, pattern: str, k: int) -> None:
        """This member's part of iteration ``k`` of ``pattern`` begins (its go arrived)."""
        if pattern == "a2a":
            self._put(f"{self._root}/a2a/{k}/{self._me}")
            self._vote(k)  # its own
        elif pattern == "call" and self._me == self._caller:
            if self._n == 1:
                self._on_done("call", k, time.perf_counter())
            else:
                self._put(f"{self._root}/call/{k}")
        elif pattern not in PATTERNS:
            raise ValueError(f"no floor pattern {pattern!r}")

    @staticmethod
    def _k(sample: zenoh.Sample, back: int) -> int:
        return int(str(sample.key_expr).split("/")[-back])

    def _on_vote(self, sample: zenoh.Sample) -> None:
        with self._lock:
            self.received["a2a"] += 1
        self._vote(self._k(sample, 2))

    def _vote(self, k: int) -> None:
        with self._lock:
            n = self._votes[k] = self._votes.get(k, 0) + 1
            if n == self._n:
                del self._votes[k]
        if n == self._n:
            self._on_done("a2a", k, time.perf_counter())

    def _count(self, pattern: str) -> None:
        with self._lock:
            self.received[pattern] += 1

    def _on_call(self, sample: zenoh.Sample) -> None:
        self._count("call")
        if self._me != self._caller:
            self._put(f"{self._root}/to/{self._caller}/{self._k(sample, 1)}/{self._me}")

    def _on_ballot(self, sample: zenoh.Sample) -> None:
        k = self._k(sample, 2)
        with self._lock:
            self.received["call"] += 1
            n = self._ballots[k] = self._ballots.get(k, 0) + 1
            if n == self._n - 1:
                del self._ballots[k]
        if n == self._n - 1:
            self._put(f"{self._root}/result/{k}")
            self._on_done("call", k, time.perf_counter())  # the caller holds the result

    def _on_result(self, sample: zenoh.Sample) -> None:
        self._count("call")
        self._on_done("call", self._k(sample, 1), time.perf_counter())

    def close(self) -> None:
        """Undeclare the subscribers."""
        for sub in self._subs:
            sub.undeclare()
        self._subs.clear()
