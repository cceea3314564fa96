"""Repeated warnings are rate-limited: counted, summed up, never tens of thousands of lines."""

from __future__ import annotations

import asyncio
import json

import pytest
import structlog

from bite.bus import Bus, BusConfig, Codec
from bite.chaos.procs import rejections
from bite.interactions.s3 import Done
from bite.logs import BURST, RepeatLimit, configure_logging, flush_repeats

from aibo_helpers import until
from conftest import raw_session


def test_beyond_the_burst_warnings_are_counted_and_the_next_window_says_how_many() -> None:
    """Within a window at most BURST of one kind pass; the first after it carries the count."""
    now = [0.0]
    limit = RepeatLimit(burst=3, window=10.0, clock=lambda: now[0])
    passed = 0
    for _ in range(10):
        try:
            limit(None, "warning", {"event": "message_dropped", "reason": "sender 'x' does not match key"})
            passed += 1
        except structlog.DropEvent:
            pass
    assert passed == 3
    assert limit(None, "warning", {"event": "message_dropped", "reason": "malformed message"})  # another kind
    assert limit(None, "error", {"event": "message_dropped", "reason": "sender 'x' does not match key"})  # errors pass
    now[0] = 11.0
    ev = limit(None, "warning", {"event": "message_dropped", "reason": "sender 'x' does not match key"})
    assert ev["repeats_suppressed"] == 7 and limit.pending() == []


async def test_a_flood_of_refused_messages_logs_a_few_lines_and_a_summary(
    router: tuple[str, ...], capsys: pytest.CaptureFixture[str]
) -> None:
    """Real zenoh: 3,000 decodable s3.done under the wrong key reach a bus; its log keeps BURST of
    them, and the summary at the end counts the rest (the chaos log reader sums both)."""
    import zenoh

    configure_logging("warning", json=True)
    n = 3000
    async with Bus("m", "a", BusConfig(connect=router)) as a:
        raw = await asyncio.to_thread(raw_session, router)
        codec = Codec()

        def flood() -> None:  # another thread, as a flooder is another process
            for i in range(n):
                msg = codec.encode(Done(sender="b", instance=f"real~{i % 7}"))  # b's done under c's key
                raw.put(
                    f"bite/m/team/team/real~{i % 7}/s3.done/c", msg, congestion_control=zenoh.CongestionControl.BLOCK
                )

        try:
            await asyncio.to_thread(flood)
            await until(lambda: a.counters.spoofed + a.counters.overflow >= n, within=30)
        finally:
            await asyncio.to_thread(raw.close)
        spoofed = a.counters.spoofed
    flush_repeats()
    log = capsys.readouterr().err
    lines = [json.loads(ln) for ln in log.splitlines() if ln.startswith("{")]
    dropped = [e for e in lines if e["event"] == "message_dropped"]
    assert len(dropped) <= BURST + 1
    (summary,) = [e for e in lines if e["event"] == "log_repeats_suppressed"]
    assert summary["repeated"] == "message_dropped" and summary["count"] == spoofed - len(dropped)
    assert rejections(log) == {"impersonation": spoofed}
