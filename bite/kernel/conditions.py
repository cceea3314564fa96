"""The condition language of preconditions (``when``) and termination conditions (``until``).

A small, safe expression language over world-model facts; it is parsed once into a tree and
evaluated against a mapping of fact values. Nothing is ever passed to ``eval``.

Grammar (lowest precedence first)::

    expr    := or
    or      := and ("or" and)*
    and     := not ("and" not)*
    not     := "not" not | compare
    compare := operand (("<" | "<=" | ">" | ">=" | "==" | "!=") operand)?
    operand := NUMBER | "-" NUMBER | "true" | "false" | STRING | NAME | "(" expr ")"

Names are fact names (``peers_seen``, ``progress``); strings are in double or single quotes.
A parse error raises :class:`ConditionSyntaxError` with the column. Evaluation never raises: a
comparison between values of different kinds is false, and a fact missing from the mapping makes
the comparison it sits in false.
"""

from __future__ import annotations

import operator
import re
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

from .errors import BiteError

Value = float | int | bool | str

__all__ = ["Condition", "ConditionSyntaxError", "Value", "parse_condition"]


class ConditionSyntaxError(BiteError):
    """A condition that does not parse; ``column`` is 1-based."""

    def __init__(self, text: str, column: int, reason: str) -> None:
        super().__init__(f"{reason} at column {column} in {text!r}")
        self.text = text
        self.column = column
        self.reason = reason


_TOKEN = re.compile(
    r"\s*(?:(?P<num>\d+(?:\.\d*)?(?:[eE][-+]?\d+)?|\.\d+)"
    r"|(?P<str>\"[^\"]*\"|'[^']*')"
    r"|(?P<name>[A-Za-z_][A-Za-z0-9_.]*)"
    r"|(?P<op><=|>=|==|!=|<|>|\(|\)|-))"
)
_KEYWORDS = {"and", "or", "not", "true", "false"}
_COMPARE: dict[str, Callable[[Any, Any], bool]] = {
    "<": operator.lt,
    "<=": operator.le,
    ">": operator.gt,
    ">=": operator.ge,
    "==": operator.eq,
    "!=": operator.ne,
}


class _Missing:
    """Marks a fact that the mapping does not hold."""


_MISSING = _Missing()


@dataclass(frozen=True, slots=True)
class _Lit:
    value: Value


@dataclass(frozen=True, slots=True)
class _Name:
    name: str


@dataclass(frozen=True, slots=True)
class _Not:
    arg: _Node


@dataclass(frozen=True, slots=True)
class _Bool:
    op: str  # "and" | "or"
    args: tuple[_Node, ...]


@dataclass(frozen=True, slots=True)
class _Cmp:
    op: str
    left: _Node
    right: _Node


_Node = _Lit | _Name | _Not | _Bool | _Cmp


def _kind(v: object) -> str:
    if isinstance(v, bool):
        return "bool"
    if isinstance(v, (int, float)):
        return "number"
    return "text" if isinstance(v, str) else "other"


def _value(node: _Node, facts: Mapping[str, Value]) -> object:
    if isinstance(node, _Lit):
        return node.value
    if isinstance(node, _Name):
        return facts.get(node.name, _MISSING)
    return _truth(node, facts)


def _truth(node: _Node, facts: Mapping[str, Value]) -> bool:
    if isinstance(node, _Bool):
        if node.op == "and":
            return all(_truth(a, facts) for a in node.args)
        return any(_truth(a, facts) for a in node.args)
    if isinstance(node, _Not):
        return not _truth(node.arg, facts)
    if isinstance(node, _Cmp):
        left, right = _value(node.left, facts), _value(node.right, facts)
        if left is _MISSING or right is _MISSING or _kind(left) != _kind(right):
            return False
        return _COMPARE[node.op](left, right)
    value = _value(node, facts)
    return value is True or (_kind(value) == "number" and value != 0)


@dataclass(frozen=True)
class Condition:
    """A parsed condition: ``evaluate(facts)`` gives its truth, ``names`` the facts it reads."""

    text: str
    tree: _Node
    names: frozenset[str]

    def evaluate(self, facts: Mapping[str, Value]) -> bool:
        """True when the condition holds for these fact values (never raises)."""
        return _truth(self.tree, facts)

    def __str__(self) -> str:
        return self.text


class _Parser:
    def __init__(self, text: str) -> None:
        self.text = text
        self.tokens: list[tuple[str, str, int]] = []
        pos = 0
        while pos < len(text):
            if text[pos:].strip() == "":
                break
            m = _TOKEN.match(text, pos)
            if m is None or m.end() == pos:
                col = pos + 1 + (len(text[pos:]) - len(text[pos:].lstrip()))
                raise ConditionSyntaxError(text, col, f"unexpected character {text[col - 1]!r}")
            kind = m.lastgroup or ""
            tok = m.group(kind)
            col = m.start(kind) + 1
            if kind == "name" and tok in _KEYWORDS:
                kind = tok
            self.tokens.append((kind, tok, col))
            pos = m.end()
        self.i = 0
        self.names: set[str] = set()

    def peek(self) -> tuple[str, str, int]:
        if self.i < len(self.tokens):
            return self.tokens[self.i]
        return ("end", "", len(self.text) + 1)

    def take(self) -> tuple[str, str, int]:
        tok = self.peek()
        self.i += 1
        return tok

    def fail(self, reason: str) -> ConditionSyntaxError:
        return ConditionSyntaxError(self.text, self.peek()[2], reason)

    def parse(self) -> _Node:
        if not self.tokens:
            raise ConditionSyntaxError(self.text, 1, "empty condition")
        node = self.parse_bool("or")
        if self.peek()[0] != "end":
            raise self.fail(f"unexpected {self.peek()[1]!r}")
        return node

    def parse_bool(self, op: str) -> _Node:
        sub: Callable[[], _Node] = (lambda: self.parse_bool("and")) if op == "or" else self.parse_not
        args = [sub()]
        while self.peek()[0] == op:
            self.take()
            args.append(sub())
        return args[0] if len(args) == 1 else _Bool(op, tuple(args))

    def parse_not(self) -> _Node:
        if self.peek()[0] == "not":
            self.take()
            return _Not(self.parse_not())
        return self.parse_compare()

    def parse_compare(self) -> _Node:
        left = self.parse_operand()
        kind, tok, _ = self.peek()
        if kind == "op" and tok in _COMPARE:
            self.take()
            return _Cmp(tok, left, self.parse_operand())
        return left

    def parse_operand(self) -> _Node:
        kind, tok, _ = self.peek()
        if kind == "num":
            self.take()
            return _Lit(float(tok) if any(c in tok for c in ".eE") else int(tok))
        if kind == "op" and tok == "-":
            self.take()
            if self.peek()[0] != "num":
                raise self.fail("a number must follow '-'")
            num = self.parse_operand()
            assert isinstance(num, _Lit) and not isinstance(num.value, (bool, str))
            return _Lit(-num.value)
        if kind in ("true", "false"):
            self.take()
            return _Lit(kind == "true")
        if kind == "str":
            self.take()
            return _Lit(tok[1:-1])
        if kind == "name":
            self.take()
            self.names.add(tok)
            return _Name(tok)
        if kind == "op" and tok == "(":
            self.take()
            node = self.parse_bool("or")
            if self.peek()[1] != ")":
                raise self.fail("missing ')'")
            self.take()
            return node
        if kind == "end":
            raise self.fail("condition ends too early")
        raise self.fail(f"unexpected {tok!r}")


def parse_condition(text: str) -> Condition:
    """Parse a condition; raise :class:`ConditionSyntaxError` naming the column on bad input."""
    parser = _Parser(text)
    tree = parser.parse()
    return Condition(text=text, tree=tree, names=frozenset(parser.names))
