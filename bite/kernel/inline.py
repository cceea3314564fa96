"""Awaiting code under a time bound, without arming a timer when the code never waits.

Most of what the kernel awaits at a decision returns without suspending even once: a one-step
protocol that sends nothing (SF1, SF2, SF7: the rule is computed on the spot), the ``stop`` of a
behavior that holds nothing. Arming ``asyncio.timeout`` for each (a timer handle scheduled and
cancelled on the loop) is then pure cost. :func:`bounded` first drives the coroutine by hand,
exactly as ``await`` would: if it finishes at once, no timer was needed; if it suspends, the rest
of it is awaited under the bound as usual (:class:`_Resume` hands the coroutine back to the
running task where it stopped), so a slow one is still cut off and cancelled in time.
"""

from __future__ import annotations

import asyncio
from collections.abc import Coroutine, Generator
from typing import Any

__all__ = ["bounded"]


class _Resume:
    """The rest of a coroutine that suspended once, awaitable by the task that started it.

    It passes what the coroutine yields (the future it waits on) up to the task, and what the task
    sends or throws in (a result, a cancellation) down to the coroutine: what ``await`` does.
    """

    __slots__ = ("_coro", "_signal")

    def __init__(self, coro: Coroutine[Any, Any, Any], signal: Any) -> None:
        self._coro = coro
        self._signal = signal

    def __await__(self) -> Generator[Any, Any, Any]:
        coro, signal = self._coro, self._signal
        while True:
            try:
                sent = yield signal
            except GeneratorExit:
                coro.close()
                raise
            except BaseException as exc:  # thrown in by the task: a cancellation, say
                try:
                    signal = coro.throw(exc)
                except StopIteration as stop:
                    return stop.value
            else:
                try:
                    signal = coro.send(sent)
                except StopIteration as stop:
                    return stop.value


async def bounded(coro: Coroutine[Any, Any, Any], seconds: float) -> bool:
    """Await ``coro``; False if ``seconds`` passed first (it was cancelled then).

    An exception ``coro`` raises (its own ``TimeoutError`` included) propagates as from ``await``.
    """
    try:
        signal = coro.send(None)
    except StopIteration:
        return True  # it never waited: no timer was armed
    bound = asyncio.timeout(seconds)
    try:
        async with bound:
            await _Resume(coro, signal)
    except TimeoutError:
        if bound.expired():
            return False
        raise
    return True
