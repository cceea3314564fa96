"""Deterministic rules every member computes alike, without messages.

They are SF1's and SF2's rules, and the kernel's defaults where a point has no interaction bound.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence

from .graph import Behavior

__all__ = ["allocate_by_ids", "first_enabled"]


def first_enabled(candidates: Sequence[str]) -> str:
    """The first candidate in graph order: what the lowest-id member would pick (SF1)."""
    return candidates[0]


def allocate_by_ids(
    members: Iterable[str], children: Sequence[Behavior], *, taken: Mapping[str, int] | None = None
) -> dict[str, str]:
    """Assign children by robot id (SF2).

    Robots in id order take the children in declared order, one each; robots left over then go
    round-robin to the children that still have room (``members`` quota). A robot for which no
    child has room is left unassigned. ``taken`` counts robots already placed per child (by an
    earlier phase of a protocol), so quotas hold across both.
    """
    robots = sorted(members)
    n = len(robots)
    earlier = taken or {}
    load: dict[str, int] = {}
    room: dict[str, int] = {}
    for c in children:
        load[c.name] = earlier.get(c.name, 0)
    for c in children:
        room[c.name] = c.members if c.members is not None else n + load[c.name]
    out: dict[str, str] = {}
    order = [c.name for c in children]
    nxt = 0  # robots[nxt:] are still unassigned
    for name in order:
        if nxt == n:
            break
        if load[name] == 0 and room[name] > 0:
            out[robots[nxt]] = name
            nxt += 1
            load[name] += 1
    i = 0
    while nxt < n:
        open_ = [c for c in order if load[c] < room[c]]
        if not open_:
            break
        name = open_[i % len(open_)]
        out[robots[nxt]] = name
        nxt += 1
        load[name] += 1
        i += 1
    return out
