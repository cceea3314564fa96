"""The bridge from zenoh's threads into asyncio, in batches.

:class:`Relay` (what an agent's bus uses for everything it hears) is a subscriber callback (which
zenoh-python runs on a thread of its own per subscriber, see below): a sample joins a pending
batch, and one ``call_soon_threadsafe`` hands the batch to the loop. No thread of ours waits for
samples, so an idle agent wakes nothing: a thread blocked in a zenoh handler's ``recv()`` is woken
about ten times a second by zenoh-python itself, each time taking the GIL, whether or not anything
came (measured with ``strace``).

:class:`Bridge` is for a reader that must push back instead of dropping (the tap records every
message of a mission, through a bounded FIFO handler that holds zenoh back when full): one reader
thread per handler blocks in ``recv()`` (the GIL is released), drains what else is
queued with ``try_recv()`` up to ``max_batch``, and hands the batch to the loop with a single
``call_soon_threadsafe``: one hand-off per batch, not per sample. An optional ``sort`` runs on the
reader thread first and may hold samples back (the bus collects a round's messages there and hands
them over when the round is complete, so the loop wakes once per round, not once per message); an
empty batch wakes nobody. The thread ends when the subscriber is undeclared (its channel closes) or
the loop is gone.

zenoh-python runs a plain Python callable on a Python thread of its own, started when the entity
is declared and ended when it is undeclared: about 0.14 ms of CPU per subscriber declared and
undeclared on this machine, 0.17 ms per question asked (measured in one process against a router
on loopback). :func:`direct` makes a callback that runs on zenoh's receiving thread instead (about
5 us each). The questions a new member of a subteam asks and the queryables that answer them
(:mod:`bite.bus.replay`), declared at every allocation that binds a robot to a subteam and
called only when someone asks, are direct. Subscribers keep their thread: handing the team's
traffic to the loop from zenoh's own thread made decisions slower (S2 among five processes, p50
about 0.2 ms later), and a subteam's subscribers carry its traffic the same way.
"""

from __future__ import annotations

import asyncio
import threading
from collections.abc import Callable
from typing import Any

import zenoh

__all__ = ["Bridge", "Received", "Relay", "direct"]

Received = tuple[str, bytes, bool, bytes | None]  # key, payload, is_delete, attachment


def direct(callback: Callable[[Any], None]) -> Any:
    """``callback`` as a zenoh handler run on zenoh's own thread (no Python thread started for
    it): for callbacks that only hand over to the loop (a :class:`Relay`, a
    ``call_soon_threadsafe``) and never wait for anything."""
    return zenoh.handlers.Callback(callback, indirect=False)


def _convert(sample: zenoh.Sample) -> Received:
    extra = sample.attachment
    return (
        str(sample.key_expr),
        sample.payload.to_bytes(),
        sample.kind == zenoh.SampleKind.DELETE,
        None if extra is None else extra.to_bytes(),
    )


class Bridge:
    """Moves samples from one zenoh handler to ``on_batch`` on the event loop."""

    def __init__(
        self,
        loop: asyncio.AbstractEventLoop,
        handler: Any,
        on_batch: Callable[[list[Received]], None],
        name: str,
        max_batch: int = 512,
        sort: Callable[[list[Received]], list[Received]] | None = None,
    ) -> None:
        self._loop = loop
        self._handler = handler
        self._on_batch = on_batch
        self._max = max_batch
        self._sort = sort
        self.batches = 0
        self.samples = 0
        self._thread = threading.Thread(target=self._read, name=f"bite-bridge:{name}", daemon=True)

    def start(self) -> None:
        """Start the reader thread."""
        self._thread.start()

    def join(self, timeout: float = 2.0) -> None:
        """Wait for the reader to end (after its subscriber was undeclared)."""
        self._thread.join(timeout)

    def _read(self) -> None:
        while True:
            try:
                first = self._handler.recv()
            except zenoh.ZError:
                return  # undeclared: the channel is closed
            batch = [_convert(first)]
            while len(batch) < self._max:
                try:
                    more = self._handler.try_recv()
                except zenoh.ZError:
                    more = None
                if more is None:
                    break
                batch.append(_convert(more))
            self.samples += len(batch)
            if self._sort is not None:
                batch = self._sort(batch)
                if not batch:
                    continue
            self.batches += 1
            try:
                self._loop.call_soon_threadsafe(self._on_batch, batch)
            except RuntimeError:
                return  # the loop is closed


class Relay:
    """A zenoh subscriber callback that hands samples to ``on_batch`` on the event loop.

    It runs on the thread zenoh-python keeps for its subscriber (or on zenoh's own, made
    :func:`direct`), so a sample reaches the loop without waking a reader thread of ours:
    ``sort`` (as for :class:`Bridge`) may hold it back, and what goes on joins a pending batch
    that one ``call_soon_threadsafe`` delivers, however many samples join it before the loop
    runs. The pending batch is bounded (``max_pending``; beyond it samples are dropped
    and counted in ``dropped``), since a callback cannot push back on zenoh: the newest are
    dropped, or with ``ring`` the oldest (for what a newer sample supersedes: robot states).
    """

    def __init__(
        self,
        loop: asyncio.AbstractEventLoop,
        on_batch: Callable[[list[Received]], None],
        *,
        sort: Callable[[list[Received]], list[Received]] | None = None,
        max_pending: int = 4096,
        on_drop: Callable[[int], None] | None = None,
        ring: bool = False,
    ) -> None:
        self._loop = loop
        self._on_drop = on_drop
        self._on_batch = on_batch
        self._sort = sort
        self._max = max_pending
        self._ring = ring
        self._lock = threading.Lock()
        self._pending: list[Received] = []
        self.batches = 0
        self.samples = 0
        self.dropped = 0

    def __call__(self, sample: zenoh.Sample) -> None:
        batch = [_convert(sample)]
        if self._sort is not None:
            batch = self._sort(batch)
            if not batch:
                return
        with self._lock:
            self.samples += 1
            first = not self._pending
            room = self._max - len(self._pending)
            if room < len(batch):
                over = len(batch) - room
                self.dropped += over
                if self._on_drop is not None:
                    self._on_drop(over)
                if self._ring:
                    del self._pending[:over]
                else:
                    batch = batch[:room]
            self._pending += batch
        if first:
            try:
                self._loop.call_soon_threadsafe(self._flush)
            except RuntimeError:
                pass  # the loop is closed

    def _flush(self) -> None:
        with self._lock:
            batch, self._pending = self._pending, []
        if batch:
            self.batches += 1
            self._on_batch(batch)
