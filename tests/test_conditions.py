"""The condition language: parsing, evaluation, and clear errors."""

from __future__ import annotations

import pytest

from bite.kernel import ConditionSyntaxError, parse_condition


@pytest.mark.parametrize(
    ("text", "facts", "expected"),
    [
        ("x >= 3", {"x": 3}, True),
        ("x >= 3", {"x": 2.5}, False),
        ("x < 3 and y", {"x": 1, "y": True}, True),
        ("x < 3 and y", {"x": 1, "y": False}, False),
        ("not x == 1 or y != 'a'", {"x": 1, "y": "b"}, True),
        ("(a or b) and not c", {"a": False, "b": True, "c": False}, True),
        ("t == -1.5", {"t": -1.5}, True),
        ("true", {}, True),
        ('mode == "column"', {"mode": "column"}, True),
        ("n", {"n": 0}, False),
        ("n", {"n": 2}, True),
    ],
)
def test_evaluates(text: str, facts: dict[str, object], expected: bool) -> None:
    """Comparisons, and/or/not, numbers, strings and booleans evaluate as written."""
    assert parse_condition(text).evaluate(facts) is expected  # type: ignore[arg-type]


def test_names_are_the_facts_read() -> None:
    """A condition reports every fact name it reads, and no keyword."""
    assert parse_condition("peers_seen >= 2 and not (progress < 3000 or done)").names == {
        "peers_seen",
        "progress",
        "done",
    }


def test_missing_fact_and_kind_mismatch_are_false() -> None:
    """A missing fact or a comparison across kinds is false, never an exception."""
    assert parse_condition("x > 1").evaluate({}) is False
    assert parse_condition("x > 1").evaluate({"x": "text"}) is False
    assert parse_condition("not x > 1").evaluate({}) is True


@pytest.mark.parametrize(
    ("text", "column", "reason"),
    [
        ("x >= ", 6, "ends too early"),
        ("x >> 3", 4, "unexpected '>'"),
        ("x == 3)", 7, "unexpected ')'"),
        ("(x == 3", 8, "missing ')'"),
        ("x = 3", 3, "unexpected character '='"),
        ("", 1, "empty"),
        ("__import__('os')", 11, "unexpected '('"),
    ],
)
def test_syntax_errors_name_the_column(text: str, column: int, reason: str) -> None:
    """Bad conditions raise ConditionSyntaxError with the column and what is wrong."""
    with pytest.raises(ConditionSyntaxError) as info:
        parse_condition(text)
    assert info.value.column == column
    assert reason in str(info.value)
