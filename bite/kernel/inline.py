"""Running code where it stands until it first waits: no timer, no task for code that never waits.

Much of what the kernel awaits at a decision returns without suspending even once: a one-step
protocol that sends nothing (SF1, SF2, SF7: the rule is computed on the spot), the ``stop`` of a
behavior that holds nothing, an atomic behavior that only sets something and returns. Arming
``asyncio.timeout`` for each (a timer scheduled and cancelled) or creating a task for each (two
turns of the event loop: the task's first step, then the kernel's wake-up) is then pure cost.

:func:`drive` runs a coroutine by hand exactly as ``await`` would, up to its first suspension.
If it finished, nothing else is needed. If it suspended, what is left of it (:class:`Started`)
goes on where it stopped: awaited (under a time bound, :func:`bounded`) or handed to a task
(``create_task`` accepts it), so slow code is still bounded, cancelled and run concurrently as
before. The caller chooses the context the first part runs in (a task's copied context, say).
"""

from __future__ import annotations

import asyncio
from collections.abc import Coroutine, Generator
from typing import Any

__all__ = ["Started", "bounded", "drive", "within"]


class Started(Coroutine[Any, Any, None]):
    """A coroutine already run to its first suspension, to be awaited or run by a task.

    Its first step hands over what the coroutine yielded then (the future it waits on); every
    later step passes what the awaiting task sends or throws in (a result, a cancellation) on to
    the coroutine, which is what ``await`` does. A cancellation thrown in before that first step
    still reaches the coroutine, so its clean-up runs.
    """

    __slots__ = ("_coro", "_first", "_signal")

    def __init__(self, coro: Coroutine[Any, Any, Any], signal: Any) -> None:
        self._coro = coro
        self._signal = signal
        self._first = True

    def send(self, value: Any) -> Any:
        if self._first:
            self._first = False
            signal, self._signal = self._signal, None
            return signal
        return self._coro.send(value)

    def throw(self, typ: Any, val: Any = None, tb: Any = None) -> Any:
        self._first = False
        self._signal = None
        if val is None and tb is None:
            return self._coro.throw(typ)
        return self._coro.throw(typ, val, tb)

    def close(self) -> None:
        self._coro.close()

    def __next__(self) -> Any:
        return self.send(None)

    def __iter__(self) -> Started:
        return self

    def __await__(self) -> Generator[Any, Any, None]:
        return self  # a generator-like iterator, as await needs


def drive(coro: Coroutine[Any, Any, Any]) -> Started | None:
    """Run ``coro`` up to its first suspension: None if it finished there (its return value is
    dropped), else what is left of it. An exception it raises first propagates from here."""
    try:
        signal = coro.send(None)
    except StopIteration:
        return None
    return Started(coro, signal)


async def bounded(coro: Coroutine[Any, Any, Any], seconds: float) -> bool:
    """Await ``coro``; False if ``seconds`` passed first (it was cancelled then).

    No timer is armed when ``coro`` never waits. An exception ``coro`` raises (its own
    ``TimeoutError`` included) propagates as from ``await``.
    """
    rest = drive(coro)
    if rest is None:
        return True
    return await within(rest, seconds)


async def within(rest: Started, seconds: float) -> bool:
    """Await what is left of a coroutine :func:`drive` started; False if ``seconds`` passed
    first (it was cancelled then). :func:`bounded` is :func:`drive` then this.

    The bound is what ``asyncio.timeout`` does (the task cancelled when it falls due, that one
    cancellation taken back and turned into the result), with one timer and no context manager:
    a cancellation from elsewhere, before or with the bound's, still propagates.

    Why not ``asyncio.timeout`` itself: it is the kernel's hottest bound (every step of a
    protocol that waits for a message), and measured on a coroutine that suspends once (seven
    alternating passes of 20,000, least per pass), the bound costs 2.7 us here against 4.4 us
    for ``async with asyncio.timeout(...)`` (5.5 against 7.2 us with the await itself, 2.8 us
    bare): a context manager, a reschedule and a loop lookup more per wait.
    """
    task = asyncio.current_task()
    if task is None:
        raise RuntimeError("within() must be awaited in a task")
    cancelling = task.cancelling()
    due: list[bool] = []
    timer = task.get_loop().call_later(seconds, _fall_due, task, due)
    try:
        await rest
    except asyncio.CancelledError:
        if due and task.uncancel() <= cancelling:
            return False  # the bound cancelled it, and nothing else asked to
        raise
    except Exception:
        if due:  # it swallowed the bound's cancellation, then failed: the error goes on, not the cancel
            task.uncancel()
        raise
    finally:
        timer.cancel()
    if due:  # it fell due as the coroutine finished (it swallowed the cancellation): take it back
        task.uncancel()
    return True


def _fall_due(task: asyncio.Task[Any], due: list[bool]) -> None:
    due.append(True)
    task.cancel()
