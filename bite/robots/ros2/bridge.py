"""The hand-off from rclpy's executor thread to the agent's asyncio loop.

rclpy calls back on its own thread; the agent's loop must never wait on it. A callback stores
what it got in the driver's one slot (latest wins) and wakes the loop through
:meth:`Wakeup.notify`: at most one ``call_soon_threadsafe`` is outstanding at a time, so a burst
of messages while the loop is busy costs one wake-up (the rest are counted in ``coalesced``), and
nothing queues up, whatever the rates.
"""

from __future__ import annotations

import asyncio
import threading
from collections.abc import Callable

__all__ = ["Wakeup"]


class Wakeup:
    """Wake ``on_wake`` on ``loop`` from any thread, coalescing wake-ups that are still pending."""

    def __init__(self, loop: asyncio.AbstractEventLoop, on_wake: Callable[[], None]) -> None:
        self._loop = loop
        self._on_wake = on_wake
        self._lock = threading.Lock()
        self._pending = False
        self.wakeups = 0  # call_soon_threadsafe calls made
        self.coalesced = 0  # notifications folded into one already pending
        self.after_close = 0  # notifications after the loop closed (dropped)

    def notify(self) -> None:
        """Say something changed (thread-safe, never blocks on the loop)."""
        with self._lock:
            if self._pending:
                self.coalesced += 1
                return
            self._pending = True
            self.wakeups += 1
        try:
            self._loop.call_soon_threadsafe(self._wake)
        except RuntimeError:  # the loop is closed: nobody is listening any more
            with self._lock:
                self._pending = False
                self.after_close += 1

    def _wake(self) -> None:
        with self._lock:
            self._pending = False
        self._on_wake()
