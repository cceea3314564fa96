"""The squads spec of the scale benchmark: a team of N robots in squads of 5.

The team's first behavior allocates it into squads (SF2: no messages); each squad then takes three
SF8 votes among itself, one after the other, and ends by S3 among itself. Nothing team-wide follows
the first behavior, so what a squad member needs to hear is its own squad's traffic only: 15
votes and 5 S3 ``done``s (its own among them), whatever the size of the team. After its squad
ends, each robot lingers alone (``LINGER`` s, no interaction) before its mission ends, so the
squads overlap: without it a robot whose squad finished first would stop counting what the
other squads still send, and the counts would measure who finished first.

``python -m bench.squads N > squads.yaml`` prints the spec for N robots (N a multiple of 5).
"""

from __future__ import annotations

import sys
from pathlib import Path

__all__ = ["SQUAD", "VOTES", "squads_spec", "write_squads"]

SQUAD = 5
VOTES = 3  # SF8 votes per squad
LINGER = 1.0  # seconds each robot stays after its squad ended (robot time)

TASKS = """\
from bite import Taskwork


class Linger(Taskwork):
    \"\"\"Stay still for ``seconds`` of robot time, then end.\"\"\"

    async def run(self) -> None:
        await self.ctx.clock.sleep(float(self.ctx.params["seconds"]))
"""


def squads_spec(n: int) -> str:
    """The spec's YAML for ``n`` robots (ids r000, r001, ...; SF2 puts robots i, i + K, ... in squad i)."""
    if n < SQUAD or n % SQUAD:
        raise ValueError(f"a squads team has a multiple of {SQUAD} robots, not {n}")
    k = n // SQUAD
    lines = [
        f"# {n} robots in {k} squads of {SQUAD}: each squad takes {VOTES} SF8 votes among itself, then S3",
        "mission: squads",
        "robots:",
        *(f"  - {{id: r{i:03d}, start: [{(i // 10) * 600}, {(i % 10) * 600}, 0]}}" for i in range(n)),
        "start: squads",
        "behaviors:",
        f"  squads: {{team: true, children: [{', '.join(f'squad_{j}' for j in range(k))}], next: [linger]"
        + (", allocate: SF2}" if k > 1 else "}"),  # one squad: no allocation point
        f'  linger: {{taskwork: "squads_tasks:Linger", params: {{seconds: {LINGER}}}}}',
    ]
    ends = 'until: "true"'  # an atomic step that ends at once: its point comes straight after
    for j in range(k):
        lines.append(f"  squad_{j}: {{team: true, members: {SQUAD}, children: [v0_{j}], terminate: S3}}")
        lines.append(f"  v0_{j}: {{team: true, {ends}, next: [a1_{j}, b1_{j}], decide: SF8}}")
        for step in range(1, VOTES):
            for x in "ab":
                nxt = f"[a{step + 1}_{j}, b{step + 1}_{j}]"
                lines.append(f"  {x}{step}_{j}: {{team: true, {ends}, next: {nxt}, decide: SF8}}")
        for x in "ab":
            lines.append(f"  {x}{VOTES}_{j}: {{team: true, {ends}}}")
    lines += ["settings:", "  join_timeout: 120", "  mission_timeout: 300", ""]
    return "\n".join(lines)


def write_squads(folder: Path, n: int) -> Path:
    """Write the spec for ``n`` robots (and its taskwork, ``squads_tasks.py``) into ``folder``; its path."""
    (folder / "squads_tasks.py").write_text(TASKS)
    path = folder / f"squads-{n}.yaml"
    path.write_text(squads_spec(n))
    return path


if __name__ == "__main__":
    print(squads_spec(int(sys.argv[1]) if len(sys.argv) > 1 else 10), end="")
