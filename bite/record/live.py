"""Recording a whole team run: :func:`bite.team.runner.run_team` with a recorder on its router."""

from __future__ import annotations

import asyncio
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ..bus import BusConfig
from .recorder import Recorder

if TYPE_CHECKING:
    from ..spec import Team
    from ..team.runner import TeamReport

__all__ = ["record_team"]


async def record_team(team: Team, path: str | Path, **run_team_options: Any) -> tuple[TeamReport, Recorder]:
    """Run ``team`` with :func:`~bite.team.runner.run_team` and record its traffic into ``path``.

    The recorder's tap subscribes as soon as the team's router listens, before any robot starts,
    and is closed after the last robot has ended; the file is closed (summary written) whatever
    happens, Ctrl-C included. Returns the team's report and the closed recorder (its ``counts``).
    """
    from ..team.runner import run_team

    rec = Recorder(path, mission=team.spec.mission)
    with rec:
        async with asyncio.TaskGroup() as tg:
            tasks: list[asyncio.Task[None]] = []

            async def attach(endpoints: tuple[str, ...]) -> None:
                ready = asyncio.Event()
                tasks.append(tg.create_task(rec.record_tap(BusConfig(connect=endpoints), ready=ready), name="recorder"))
                await ready.wait()

            try:
                report = await run_team(team, on_router=attach, recorder=rec, **run_team_options)
            finally:
                for t in tasks:
                    t.cancel()
    return report, rec
