"""A team run with its live monitor beside it: what ``bite run --monitor`` needs.

:func:`monitored` runs any awaitable (normally :func:`bite.team.runner.run_team`, told to listen on
``endpoints``) and, in the same task group, a monitor whose read-only tap connects to those
endpoints (it waits, bounded, for the router the run starts). When the run ends the monitor
either stops with it or, with ``keep``, goes on showing the final view until cancelled (Ctrl-C).
"""

from __future__ import annotations

import asyncio
from collections.abc import Awaitable, Callable
from typing import TypeVar

from ..bus import BusConfig
from ..spec import Team
from .server import MonitorError, serve_monitor, tap_events
from .state import MonitorState

__all__ = ["monitored"]

T = TypeVar("T")


async def monitored(
    team: Team,
    run: Callable[[], Awaitable[T]],
    endpoints: tuple[str, ...],
    *,
    host: str = "127.0.0.1",
    port: int = 8765,
    ready: Callable[[str], None] | None = None,
    keep: bool = False,
    state: MonitorState | None = None,
    on_result: Callable[[T], None] | None = None,
) -> T:
    """Start the page of ``team`` on ``host:port``, then await ``run()``; return what it returned.

    ``endpoints`` are where the run's router listens (give ``run_team`` the same ``listen``).
    The run starts only once the page listens, so a taken port (:class:`MonitorError`) stops
    everything before a robot moves; if the run fails, the monitor stops and the run's error is
    raised as it was (not wrapped in an exception group). ``on_result`` is handed the run's
    result as soon as it is there: with ``keep``, before the page goes on until cancelled, so a
    caller can report the mission without waiting for the page to close.
    """
    loop = asyncio.get_running_loop()
    listening: asyncio.Future[None] = loop.create_future()

    def up(url: str) -> None:
        listening.set_result(None)
        if ready is not None:
            ready(url)

    events = tap_events(team.spec.mission, BusConfig(connect=endpoints))
    over = asyncio.Event()  # the run returned: the page, kept or not, shows the mission ended
    try:
        async with asyncio.TaskGroup() as tg:
            page = tg.create_task(serve_monitor(team, events, host, port, up, state=state, over=over), name="monitor")
            await asyncio.wait([page, listening], return_when=asyncio.FIRST_COMPLETED)
            if page.done():  # it could not listen
                await page  # raises the monitor's error
                raise MonitorError("the monitor stopped before it listened")
            result = await run()
            over.set()
            if on_result is not None:
                on_result(result)
            if not keep:
                page.cancel()
    except ExceptionGroup as group:
        errors = list({id(e): e for e in group.exceptions}.values())
        if len(errors) == 1:
            raise errors[0] from None
        raise
    return result
