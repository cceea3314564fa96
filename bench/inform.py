"""Benchmark 3: information sharing on one formation mission, Algorithm 2 against broadcast-everything."""

from __future__ import annotations

import asyncio
from pathlib import Path
from typing import Any

from bite.spec import load_team
from bite.team.runner import run_team, team_config

FORMATION = Path(__file__).resolve().parent.parent / "examples" / "formation" / "formation.yaml"


async def run(quick: bool) -> dict[str, Any]:
    """Messages and bytes of world-model traffic (informs) for each mode, and the ratio."""
    team = load_team(FORMATION)
    out: dict[str, Any] = {}
    for mode in ("focused", "broadcast"):
        async with asyncio.timeout(180):
            report = await run_team(team, team_config(team, speed=20.0, inform=mode))
        if not report.ok:
            raise RuntimeError(f"the {mode} mission failed: {[r.error for r in report.reports]}")
        informs = report.kinds().get("inform", 0)
        # bytes of informs: total coordination bytes minus the protocol messages' share is not
        # separable from the report, so count informs and all coordination bytes
        out[mode] = {
            "inform_messages": informs,
            "messages": int(report.total("messages")),
            "bytes": int(report.total("bytes")),
            "task_s": round(report.robot_task_s, 2),
        }
        print(f"  inform: {mode} done", flush=True)
    f, b = out["focused"], out["broadcast"]
    out["bytes_ratio"] = round(f["bytes"] / b["bytes"], 4) if b["bytes"] else None
    out["messages_ratio"] = round(f["messages"] / b["messages"], 4) if b["messages"] else None
    return out
