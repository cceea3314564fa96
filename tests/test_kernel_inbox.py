"""The kernel's inbox (one reader, bounded events, one wake-up that always fits) and its cost bench."""

from __future__ import annotations

import asyncio

from bite.kernel import BehaviorGraph, Inbox, Truths
from bite.kernel.interfaces import WAKE, Finished, Lost, Ready

from kernel_helpers import B, Recorder, controls


async def test_events_come_out_in_order_and_a_waiting_reader_wakes() -> None:
    """Events are read in the order they were queued; a reader waiting on an empty inbox wakes on the next."""
    inbox = Inbox()
    assert inbox.empty()
    assert inbox.put_nowait(Ready(1)) and inbox.put_nowait(Finished(1, None))
    assert await inbox.get() == Ready(1)
    assert await inbox.get() == Finished(1, None)
    reader = asyncio.get_running_loop().create_task(inbox.get())
    await asyncio.sleep(0)
    assert not reader.done()
    inbox.put_nowait(Lost("b"))
    async with asyncio.timeout(2):
        assert await reader == Lost("b")


async def test_truths_always_fit_and_coalesce_into_one_wake() -> None:
    """Posting truths into a full inbox neither waits nor fails; many posts leave one wake and the newest truths."""
    inbox = Inbox(size=2)
    assert inbox.put_nowait(Ready(1)) and inbox.put_nowait(Ready(2))
    assert not inbox.put_nowait(Ready(3))  # full
    for v in range(5):
        await inbox.post(Truths(v, frozenset()))
    await inbox.post(Truths(1, frozenset()))  # older: does not replace the newest
    got = [await inbox.get() for _ in range(3)]
    assert got == [Ready(1), Ready(2), WAKE]
    assert inbox.posted.version == 4 and inbox.empty()
    await inbox.post(Truths(5, frozenset()))  # the wake was read: a new one is queued
    assert await inbox.get() is WAKE


async def test_a_behavior_event_waits_for_room_while_the_inbox_is_full() -> None:
    """put waits while the inbox holds its bound of events and goes in as soon as the loop reads one."""
    inbox = Inbox(size=1)
    inbox.put_nowait(Ready(1))
    writer = asyncio.get_running_loop().create_task(inbox.put(Finished(1, None)))
    await asyncio.sleep(0)
    assert not writer.done()
    assert await inbox.get() == Ready(1)
    async with asyncio.timeout(2):
        await writer
    assert await inbox.get() == Finished(1, None)


async def test_a_writer_cancelled_while_waiting_leaves_room_to_the_next() -> None:
    """A behavior cancelled while waiting for room is forgotten; the room goes to the next writer."""
    inbox = Inbox(size=1)
    inbox.put_nowait(Ready(1))
    loop = asyncio.get_running_loop()
    first = loop.create_task(inbox.put(Ready(2)))
    second = loop.create_task(inbox.put(Ready(3)))
    await asyncio.sleep(0)
    first.cancel()
    await asyncio.gather(first, return_exceptions=True)
    assert await inbox.get() == Ready(1)
    async with asyncio.timeout(2):
        await second
    assert await inbox.get() == Ready(3) and inbox.empty()


async def test_reallocate_reports_a_full_inbox() -> None:
    """Control.reallocate queues a lost teammate, and says False when the inbox has no room."""
    g = BehaviorGraph([B("s")], "s")
    (c,) = controls(g, ["a"], Recorder(), inbox=Inbox(size=1))
    assert c.reallocate("b")
    assert not c.reallocate("c")


def test_kernel_cost_bench_runs_every_protocol() -> None:
    """bench.kernelcost runs decisions of every protocol it lists and counts the kernel's calls."""
    from bench.kernelcost import PROTOCOLS, measure

    for protocol in PROTOCOLS:
        r = measure(protocol, iterations=4)
        assert r["protocol"] == protocol and r["n"] == 5
        assert r["cpu_us_per_agent"] > 0 and r["calls_per_agent"] > 50  # decisions really ran
