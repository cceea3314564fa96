"""Benchmark 4: kernel reaction, from a fact changing in the world model to the next behavior starting.

One agent, no coordination, no bus: a WorldModel and a Control in this process. Behavior ``s``
ends when ``tick == 1`` and is followed by ``u``, which ends when ``tick == 0`` and is followed by
``s`` again (a sequential cycle), so each toggle of ``tick`` is one switch.
"""

from __future__ import annotations

import asyncio
from typing import Any

from bite.interactions import Library
from bite.kernel import Behavior, BehaviorGraph, Control, Inbox, TeamHierarchy, parse_condition
from bite.worldmodel import FactDecl, FactStore, WorldModel

from .common import summary_ms


async def run(quick: bool) -> dict[str, Any]:
    switches = 100 if quick else 2000
    graph = BehaviorGraph(
        [
            Behavior("s", until=parse_condition("tick == 1"), next=("u",)),
            Behavior("u", until=parse_condition("tick == 0"), next=("s",)),
        ],
        "s",
    )
    started: asyncio.Queue[tuple[str, float]] = asyncio.Queue()
    loop = asyncio.get_running_loop()

    class Mark:
        def __init__(self, frame: Any) -> None:
            self.name = frame.name

        async def run(self) -> None:
            started.put_nowait((self.name, loop.time()))
            await asyncio.Event().wait()

        async def stop(self) -> None:
            return None

    inbox = Inbox()
    wm = WorldModel(graph, FactStore({"tick": FactDecl()}), "a", post=inbox.post)
    control = Control(graph, TeamHierarchy(["a"]), "a", resolve=Library(), atomic=Mark, conditions=wm, inbox=inbox)
    samples = []
    async with asyncio.TaskGroup() as tg:
        tasks = [tg.create_task(wm.run()), tg.create_task(control.run())]
        await started.get()  # s is running
        for i in range(switches):
            t0 = loop.time()
            wm.offer({"tick": (i + 1) % 2})
            _, t1 = await started.get()
            samples.append(t1 - t0)
        for t in tasks:
            t.cancel()
    return {"switches": switches, **summary_ms(samples)}
