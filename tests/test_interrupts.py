"""Interrupts (emergencies) on team behaviors: the spec, the check, and the kernel's preemption."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import pytest

from bite.errors import SpecError
from bite.spec import load_team

PATROL = """
mission: patrol
robots: [{id: a}, {id: b}, {id: c}]
facts:
  intruder: {type: number, merge: local}
  clear: {type: number}
start: patrol
behaviors:
  patrol:
    team: true
    children: [beat_a, beat_b, beat_c]
    next: [home]
    interrupts:
      - {when: "intruder > 0", do: regroup, resume: next}
  beat_a: {}
  beat_b: {}
  beat_c: {}
  regroup: {team: true, until: "clear > 0"}
  home: {team: true}
"""

Write = Callable[[str], Path]


def problems(write: Write, text: str) -> list[str]:
    with pytest.raises(SpecError) as info:
        load_team(write(text))
    return [f"{p.path}: {p.message}" for p in info.value.problems]


def test_an_interrupt_compiles_onto_its_behavior(write_spec: Write) -> None:
    """`interrupts` on a team behavior reaches the kernel's graph: condition, handler, resume."""
    team = load_team(write_spec(PATROL))
    (it,) = team.graph["patrol"].interrupts
    assert (sorted(it.when.names), it.do, it.resume) == (["intruder"], "regroup", "next")
    assert team.graph["beat_a"].interrupts == ()


@pytest.mark.parametrize(
    ("edit", "expected"),
    [
        (("patrol:\n    team: true\n", "patrol:\n"), "interrupts preempt a team behavior"),
        (("do: regroup", "do: regrup"), "unknown behavior 'regrup' (did you mean 'regroup'?)"),
        (("do: regroup", "do: beat_a"), "'beat_a' is under the interrupted behavior"),
        (("do: regroup", "do: patrol"), "'patrol' is the interrupted behavior"),
        (("regroup: {team: true,", "regroup: {"), "'regroup' is not a team behavior"),
        (("regroup: {team: true,", "regroup: {team: true, next: [home],"), "resume: next says what follows it"),
        (('"intruder > 0"', '"intruders > 0"'), "unknown fact 'intruders'"),
        (('"intruder > 0"', '"intruder >> 0"'), "condition does not parse"),
        (("resume: next", "resume: later"), "interrupts[0].resume"),
    ],
)
def test_bite_check_refuses_a_bad_interrupt(write_spec: Write, edit: tuple[str, str], expected: str) -> None:
    """Each mistake in an interrupt is refused with its path: not on a team behavior, an unknown
    or wrong handler (itself, under it, not a team behavior, with next), a bad condition or resume."""
    old, new = edit
    assert old in PATROL
    found = problems(write_spec, PATROL.replace(old, new, 1))
    assert any(p.startswith("behaviors.patrol.interrupts") and expected in p for p in found), found
