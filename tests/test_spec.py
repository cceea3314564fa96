"""The spec format and its validation: every problem at once, each with its path."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import pytest
from typer.testing import CliRunner

from bite.errors import SpecError
from bite.spec import json_schema, load_team
from bite_cli.main import app

from conftest import FORMATION

GOOD = """
mission: m
robots: [{id: a}, {id: b}]
facts: {f: {type: number}}
start: s
behaviors:
  s:
    team: true
    next: [x, y]
    decide: {use: SF8, label: p}
  x: {team: true, when: f > 1, children: [x1, x2], allocate: SF2}
  x1: {}
  x2: {}
  y: {}
configurations:
  one: {points: {p: SF1}}
"""

Write = Callable[[str], Path]


def problems(write: Write, text: str) -> list[str]:
    with pytest.raises(SpecError) as info:
        load_team(write(text))
    return [f"{p.path}: {p.message}" for p in info.value.problems]


def one(write: Write, text: str) -> str:
    found = problems(write, text)
    assert len(found) == 1, found
    return found[0]


def test_good_spec_loads(write_spec: Write) -> None:
    """A correct spec compiles to a graph with its points bound."""
    team = load_team(write_spec(GOOD))
    assert team.robots == ["a", "b"]
    assert team.graph["s"].points["decide"].protocol == "SF8"
    assert team.graph.parent("x1") == "x"


def test_configuration_rebinds_by_label(write_spec: Write) -> None:
    """A named configuration rebinds labelled points without touching the graph."""
    team = load_team(write_spec(GOOD), "one")
    assert team.graph["s"].points["decide"].protocol == "SF1"
    assert team.graph["x"].points["allocate"].protocol == "SF2"


def test_formation_example_loads() -> None:
    """The shipped formation example is valid in every configuration it declares."""
    team = load_team(FORMATION)
    for name in team.spec.configurations:
        assert load_team(FORMATION, name).configuration == name


def test_unknown_reference(write_spec: Write) -> None:
    """A next or child naming no behavior is refused at its path."""
    msg = one(write_spec, GOOD.replace("children: [x1, x2]", "children: [x1, x3]"))
    assert msg.startswith("behaviors.x.children[1]") and "unknown behavior 'x3'" in msg


def test_decomposition_cycle(write_spec: Write) -> None:
    """A behavior that is its own ancestor is refused; a sequential cycle is fine."""
    text = GOOD.replace("x1: {}", "x1: {children: [z1, z2]}\n  z1: {children: [x]}\n  z2: {}")
    found = problems(write_spec, text)
    assert any("decomposition cycle" in p for p in found), found
    ok = GOOD.replace("  y: {}", "  y: {next: [y]}")
    load_team(write_spec(ok))


def test_sequential_edge_across_parents(write_spec: Write) -> None:
    """A next edge from a child chain to a behavior of another parent is refused."""
    msg = one(write_spec, GOOD.replace("  x1: {}", "  x1: {next: [y]}"))
    assert msg.startswith("behaviors.x1.next[0]") and "crosses parents" in msg


def test_interaction_at_wrong_kind_of_point(write_spec: Write) -> None:
    """A decide protocol bound to an allocation point is refused."""
    msg = one(write_spec, GOOD.replace("allocate: SF2", "allocate: SF1"))
    assert msg.startswith("behaviors.x.allocate") and "SF1 is a decide interaction" in msg


def test_unknown_interaction(write_spec: Write) -> None:
    """An interaction that does not exist is refused with the built-ins listed."""
    msg = one(write_spec, GOOD.replace("allocate: SF2", "allocate: SF99"))
    assert "unknown interaction 'SF99'" in msg and "SF1" in msg


def test_interaction_cycle(write_spec: Write) -> None:
    """Recursive social interactions must be finite: X uses Y uses X is refused."""
    text = GOOD.replace("allocate: SF2", "allocate: cyclic_protocols:PING")
    found = problems(write_spec, text)
    assert any("interaction cycle" in p and "PING" in p and "PONG" in p for p in found), found


def test_taskwork_that_does_not_import(write_spec: Write) -> None:
    """A taskwork class that does not import is refused with the reason."""
    msg = one(write_spec, GOOD.replace("x1: {}", "x1: {taskwork: 'no_such_module:Thing'}"))
    assert msg.startswith("behaviors.x1.taskwork") and "does not import" in msg


def test_taskwork_from_the_spec_folder(tmp_path: Path) -> None:
    """module:Class is found in the spec's own folder."""
    (tmp_path / "mytasks.py").write_text((Path(__file__).parent / "userpkg" / "mytasks.py").read_text())
    spec = tmp_path / "s.yaml"
    spec.write_text(GOOD.replace("x1: {}", "x1: {taskwork: 'mytasks:Wait'}"))
    assert load_team(spec).graph["x1"].taskwork == "mytasks:Wait"


WRONG_HOOKS = """from bite import Taskwork


class AsyncStep(Taskwork):
    async def step(self, reading):
        return True


class PlainSetup(Taskwork):
    def setup(self):
        pass

    def stop(self):
        pass
"""


def test_taskwork_hooks_of_the_wrong_kind_are_refused_naming_the_users_file_and_line(tmp_path: Path) -> None:
    """async def step (never awaited: the behavior would end at once) and a plain def setup/stop
    (awaited by the kernel) are refused by load_team and bite check, at the user's file and line,
    and by the runtime's factory before anything runs."""
    from bite.errors import TaskworkError
    from bite.taskwork import TaskworkFactory

    (tmp_path / "wrong_hooks_tasks.py").write_text(WRONG_HOOKS)
    spec = tmp_path / "s.yaml"
    text = GOOD.replace("x1: {}", "x1: {taskwork: 'wrong_hooks_tasks:AsyncStep'}")
    spec.write_text(text.replace("x2: {}", "x2: {taskwork: 'wrong_hooks_tasks:PlainSetup'}"))
    with pytest.raises(SpecError) as info:
        load_team(spec)
    found: dict[str, str] = {}
    for p in info.value.problems:
        found[p.path.split(" ")[0]] = found.get(p.path.split(" ")[0], "") + p.message + "\n"
    user = str(tmp_path / "wrong_hooks_tasks.py")
    assert f"{user}:5: AsyncStep.step is async def" in found["behaviors.x1.taskwork"]
    assert f"{user}:10: PlainSetup.setup is a plain def" in found["behaviors.x2.taskwork"]
    assert f"{user}:13: PlainSetup.stop is a plain def" in found["behaviors.x2.taskwork"]
    r = CliRunner().invoke(app, ["check", str(spec)])
    assert r.exit_code == 2 and "AsyncStep.step is async def" in r.output
    with pytest.raises(TaskworkError, match=f"{user}:5: AsyncStep.step is async def"):
        TaskworkFactory(context=lambda frame: None).resolve("wrong_hooks_tasks:AsyncStep", "x1")  # type: ignore[arg-type,return-value]


def test_a_typo_in_settings_does_not_hide_the_next_problem_there(write_spec: Write) -> None:
    """settings: {mission_timout: 5, on_split: ignore}: the unknown key and the bad value are both reported."""
    found = problems(write_spec, GOOD + "settings: {mission_timout: 5, on_split: ignore}\n")
    assert any(p.startswith("settings") and "unknown field 'mission_timout'" in p for p in found), found
    assert any(p.startswith("settings.on_split") for p in found), found


def test_condition_that_does_not_parse(write_spec: Write) -> None:
    """A condition with a syntax error is refused with the column."""
    msg = one(write_spec, GOOD.replace("when: f > 1", "when: f >> 1"))
    assert msg.startswith("behaviors.x.when") and "column 4" in msg


def test_condition_with_unknown_fact(write_spec: Write) -> None:
    """A condition naming an undeclared fact is refused, listing the declared ones."""
    msg = one(write_spec, GOOD.replace("when: f > 1", "when: g > 1"))
    assert "unknown fact 'g'" in msg and "facts: f" in msg


def test_bad_configuration(write_spec: Write) -> None:
    """A configuration naming an unknown label, or the wrong kind of protocol, is refused."""
    found = problems(write_spec, GOOD.replace("points: {p: SF1}", "points: {p: SF2, q: SF1}"))
    assert any("points.p" in p and "SF2 is an allocate interaction" in p for p in found), found
    assert any("points.q" in p and "no point is labelled 'q'" in p for p in found), found


def test_structural_errors_have_paths_and_lines(write_spec: Write) -> None:
    """Type errors and unknown fields name the path and the line in the file."""
    found = problems(write_spec, GOOD.replace("x2: {}", "x2: {members: zero, colour: red}"))
    assert any(p.startswith("behaviors.x2") and "line" in p for p in found), found


def test_every_problem_at_once(write_spec: Write) -> None:
    """Several mistakes in one spec are all reported in one refusal."""
    text = (
        GOOD.replace("children: [x1, x2]", "children: [x1, nope]")
        .replace("when: f > 1", "when: g > 1")
        .replace("allocate: SF2", "allocate: SF1")
        .replace("robots: [{id: a}, {id: b}]", "robots: [{id: a}, {id: a}]")
    )
    found = problems(write_spec, text)
    assert len(found) >= 4, found
    joined = "\n".join(found)
    for needle in ("unknown behavior 'nope'", "unknown fact 'g'", "SF1 is a decide interaction", "listed twice"):
        assert needle in joined


def test_a_type_error_does_not_hide_the_other_problems(write_spec: Write) -> None:
    """A field that does not decode is reported beside the semantic problems of the rest, in the
    order of the file, and what was left out is not judged by its default."""
    text = (
        GOOD.replace("x2: {}", "x2: {members: zero}")
        .replace("children: [x1, x2]", "children: [x1, x2, nope]")
        .replace("robots: [{id: a}, {id: b}]", "robots: [{id: a, start: [0, abc]}, {id: b}]\nsubteams: {pair: [a, b]}")
        .replace("  s:\n    team: true", "  s:\n    team: maybe")
    )
    found = problems(write_spec, text)
    assert found[0].startswith("robots[0].start") and "line" in found[0], found
    joined = "\n".join(found)
    assert "behaviors.s.team" in joined and "expected 'bool'" in joined
    assert "behaviors.x2.members" in joined
    assert "unknown behavior 'nope'" in joined  # a semantic problem, found despite the type errors
    assert "add 'team: true'" not in joined  # s's team did not decode: not judged as false
    assert "unknown robot 'a'" not in joined  # a robot with a bad start keeps its id
    assert len(found) == 4, found
    lines = [int(p.split("(line ")[1].split(")")[0]) for p in found]
    assert lines == sorted(lines)


def test_a_key_written_twice_is_refused_with_both_lines(write_spec: Write) -> None:
    """YAML keeps the last of two equal keys silently; the spec names both lines instead."""
    found = problems(
        write_spec,
        GOOD.replace("mission: m\n", "mission: m\nmission: other\n").replace("  y: {}", "  y: {}\n  y: {team: true}"),
    )
    assert any(p.startswith("mission (line 2)") and "written twice (lines 2 and 3)" in p for p in found), found
    assert any(p.startswith("behaviors.y") and "written twice" in p for p in found), found


def test_refusals_suggest_what_was_meant(write_spec: Write) -> None:
    """An unknown field or behavior names the closest known one; a bad enum lists its values."""
    found = problems(
        write_spec,
        GOOD.replace("x1: {}", "x1: {tema: true}")
        .replace("children: [x1, x2]", "children: [x1, x3]")
        .replace("facts: {f: {type: number}}", "facts: {f: {type: numbr}}"),
    )
    joined = "\n".join(found)
    assert "unknown field 'tema' (did you mean 'team'?)" in joined, found
    assert "unknown behavior 'x3' (did you mean '" in joined, found
    assert "invalid enum value 'numbr' (one of: bool, number, text)" in joined, found


@pytest.mark.parametrize(
    ("change", "wanted", "unwanted"),
    [
        # a misspelt field is not judged as its default: nxet is not "0 next behaviors"
        (("next: [x, y]", "nxet: [x, y]"), "unknown field 'nxet' (did you mean 'next'?)", "not a choice point"),
        # an unknown key inside a binding costs the binding, not the behavior's edges
        (
            ("decide: {use: SF8, label: p}", "decide: {use: SF8, lable: p}\n    children: [zz]"),
            "unknown behavior 'zz'",
            "",
        ),
        # a facts section that is not a mapping: no "unknown fact" for every condition
        (("facts: {f: {type: number}}", "facts: [f]"), "facts (line 4): expected a mapping", "unknown fact"),
        # one robot's bad start does not hide a subteam's unknown robot
        (
            ("robots: [{id: a}, {id: b}]", "robots: [{id: a, start: [0]}, {id: b}]\nsubteams: {s: [a, r9]}"),
            "unknown robot 'r9'",
            "unknown robot 'a'",
        ),
        # every bad field of one entry is reported, not only the first
        (("facts: {f: {type: number}}", "facts: {f: {type: number, merge: mx, initial: [1]}}"), "facts.f.initial", ""),
    ],
)
def test_salvaged_entries_neither_hide_nor_invent_problems(
    write_spec: Write, change: tuple[str, str], wanted: str, unwanted: str
) -> None:
    """What a partly decoded entry still says is checked; what it lost is not guessed at."""
    assert change[0] in GOOD
    joined = "\n".join(problems(write_spec, GOOD.replace(*change)))
    assert wanted in joined, joined
    assert not unwanted or unwanted not in joined, joined


def test_a_yaml_alias_loop_is_refused_not_a_crash(write_spec: Write) -> None:
    """An anchor used inside itself is a clear refusal, not a RecursionError."""
    msg = one(write_spec, GOOD.replace("  y: {}", "  y: {params: &p {q: *p}}"))
    assert "refers to a node that contains it" in msg


def test_an_empty_behavior_or_fact_entry_counts_as_empty(write_spec: Write) -> None:
    """`y:` with nothing after it is a behavior with every field at its default (not a crash)."""
    team = load_team(write_spec(GOOD.replace("  y: {}", "  y:").replace("f: {type: number}", "f: {type: number}, g:")))
    assert team.graph["y"].atomic and "g" in team.spec.facts


def test_a_bad_mission_name_says_what_a_name_is(write_spec: Write) -> None:
    """Not the pattern's regular expression: what a name may hold."""
    msg = one(write_spec, GOOD.replace("mission: m", "mission: 1m"))
    assert msg.startswith("mission") and "letters, digits, _ and -" in msg and "regex" not in msg


def test_not_yaml(write_spec: Write) -> None:
    """A file that is not YAML is refused with the line."""
    found = problems(write_spec, "mission: [unclosed\n")
    assert "not valid YAML" in found[0] and "line" in found[0]


def test_check_command_lists_problems_and_exits_2(write_spec: Write) -> None:
    """`bite check` prints every problem with its path and exits 2."""
    text = GOOD.replace("children: [x1, x2]", "children: [x1, nope]").replace("when: f > 1", "when: g > 1")
    result = CliRunner().invoke(app, ["check", str(write_spec(text))])
    assert result.exit_code == 2
    assert "2 problems" in result.output
    assert "behaviors.x.children[1]" in result.output and "behaviors.x.when" in result.output


def test_check_command_summarizes_a_good_spec() -> None:
    """`bite check` on the formation example exits 0 with the points listed."""
    result = CliRunner().invoke(app, ["check", str(FORMATION)])
    assert result.exit_code == 0, result.output
    assert "walk_t" in result.output and "allocate" in result.output and "SF2 [d]" in result.output


def test_schema_command_prints_the_json_schema() -> None:
    """`bite schema` prints a JSON Schema describing behaviors and robots."""
    result = CliRunner().invoke(app, ["schema"])
    assert result.exit_code == 0
    schema = json.loads(result.output)
    assert schema == json_schema()
    assert {"BehaviorSpec", "RobotSpec", "TeamSpec"} <= set(schema["$defs"])


def test_a_precondition_on_a_chain_head_that_nothing_chooses_is_refused(write_spec: Write) -> None:
    """Algorithm 1 starts b0 and chain heads without a choice: a `when` there is refused, with its line."""
    from bite.errors import SpecError

    path = write_spec(
        "mission: m\nrobots: [{id: a}]\nfacts: {go: {type: bool}}\nstart: s\nbehaviors:\n"
        "  s: {when: go, children: [x]}\n  x: {when: go, next: [y]}\n  y: {when: go}\n"
    )
    with pytest.raises(SpecError) as err:
        load_team(path)
    paths = [p.path for p in err.value.problems]
    assert paths == ["behaviors.s.when (line 6)", "behaviors.x.when (line 7)"]  # y is chosen by x's edge: fine
    assert "never be checked" in err.value.problems[0].message


def test_children_that_can_never_be_staffed_are_warned_about(write_spec: Write) -> None:
    """Three children for two robots: the spec runs, and bite check warns that one child never will."""
    path = write_spec(
        "mission: m\nrobots: [{id: a}, {id: b}]\nstart: s\nbehaviors:\n"
        "  s: {team: true, children: [x, y, z], allocate: SF2}\n  x: {}\n  y: {}\n  z: {}\n"
    )
    (w,) = load_team(path).warnings()
    assert "behaviors.s.children: 3 children for 2 robots: z can never be staffed" in w


def test_docs_spec_describes_every_field_of_a_fact_and_of_settings() -> None:
    """docs/spec.md names each field a fact or the settings may have (report: was once missing)."""
    from bite.spec.model import FactSpec, Settings

    from conftest import ROOT

    doc = (ROOT / "docs" / "spec.md").read_text()
    for struct in (FactSpec, Settings):
        for name in struct.__struct_fields__:
            assert f"`{name}" in doc, f"{struct.__name__}.{name}"
