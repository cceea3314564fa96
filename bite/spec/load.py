"""Reading a spec file: YAML → typed structures → checked → a :class:`Team` ready to run.

Every problem is collected before anything is refused: each section and each entry is decoded on
its own, so one bad behavior does not hide another, then the semantic checks of
:mod:`bite.spec.validate` run over what decoded. An entry that does not decode is checked too,
with its bad fields left out (a robot with a bad start keeps its id, a behavior with a bad
condition keeps its edges), so a type error does not hide a dangling reference elsewhere; only a
file that is not YAML, or a spec without its robots or behaviors, stops there. A key written twice
in one mapping is a problem too (YAML would keep the last one silently).
:class:`~bite.errors.SpecError` carries them all, sorted by line, each with the file, the path
inside it (``behaviors.walk.children[2]``) and the line.
"""

from __future__ import annotations

import difflib
import re
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import msgspec
import msgspec.inspect
import yaml

from ..errors import Problem, SpecError
from ..interactions import Library
from ..kernel import Behavior, BehaviorGraph, Interrupt, Point, TeamHierarchy, parse_condition
from ..kernel.graph import POINT_KINDS
from .model import BehaviorSpec, Binding, Configuration, FactSpec, Name, RobotSpec, Settings, TeamSpec

if TYPE_CHECKING:
    from ..robots import DriverChoice

__all__ = ["Team", "load_team", "read_spec", "spec_path"]

_AT = re.compile(r"^(?P<msg>.*?)(?: - at `\$(?P<path>[^`]*)`)?$", re.S)


@dataclass(frozen=True)
class Team:
    """A checked spec, compiled: the graph the kernel runs under one configuration."""

    spec: TeamSpec
    file: str
    graph: BehaviorGraph
    configuration: str | None
    library: Library

    def warnings(self) -> list[str]:
        """What can run but will not do what it says: children that can never be staffed."""
        out = []
        n = len(self.spec.robots)
        for b in self.graph.behaviors.values():
            if len(b.children) > n:
                spare = ", ".join(b.children[n:])
                out.append(
                    f"{self.file}: behaviors.{b.name}.children: {len(b.children)} children for {n} robots: "
                    f"{spare} can never be staffed"
                )
        return out

    @property
    def robots(self) -> list[str]:
        """Robot ids in spec order."""
        return [r.id for r in self.spec.robots]

    def driver_for(self, robot: str) -> DriverChoice | None:
        """The driver the spec names for ``robot`` (None: the run's default)."""
        from ..robots import DriverChoice

        spec = {r.id: r for r in self.spec.robots}[robot]
        return None if spec.driver is None else DriverChoice.of(spec.driver)

    def hierarchy(self) -> TeamHierarchy:
        """A fresh organization hierarchy (each agent owns one; allocation updates its links)."""
        return TeamHierarchy(self.robots, self.spec.subteams)

    def attributes(self) -> dict[str, dict[str, Any]]:
        """Each robot's attributes (color included)."""
        out: dict[str, dict[str, Any]] = {}
        for r in self.spec.robots:
            attrs: dict[str, Any] = dict(r.attributes)
            if r.color is not None:
                attrs["color"] = r.color
            out[r.id] = attrs
        return out


def spec_path(path: str, line_map: dict[str, int] | None = None) -> str:
    """``path`` with its line number appended when known."""
    if line_map and path in line_map:
        return f"{path} (line {line_map[path]})"
    return path


def _lines(
    node: yaml.Node | None,
    prefix: str = "",
    out: dict[str, int] | None = None,
    twice: list[tuple[str, int, int]] | None = None,
) -> dict[str, int]:
    """The line of every path in the file; a key written twice in one mapping goes to ``twice``
    as (path, first line, second line)."""
    out = {} if out is None else out
    if node is None:
        return out
    if prefix:
        out.setdefault(prefix, node.start_mark.line + 1)
    if isinstance(node, yaml.MappingNode):
        first: dict[str, int] = {}
        for k, v in node.value:
            key = f"{prefix}.{k.value}" if prefix else str(k.value)
            line = k.start_mark.line + 1
            if twice is not None and key in first:
                twice.append((key, first[key], line))
            first.setdefault(key, line)
            out.setdefault(key, line)
            _lines(v, key, out, twice)
    elif isinstance(node, yaml.SequenceNode):
        for i, v in enumerate(node.value):
            _lines(v, f"{prefix}[{i}]", out, twice)
    return out


class _Collector:
    def __init__(self, file: str, lines: dict[str, int]) -> None:
        self.file = file
        self.lines = lines
        self.problems: list[Problem] = []

    def add(self, path: str, message: str) -> None:
        self.problems.append(Problem(self.file, spec_path(path, self._nearest(path)), message))

    def _nearest(self, path: str) -> dict[str, int]:
        p = path
        while p and p not in self.lines:
            shorter = re.sub(r"(\.[^.\[]+|\[\d+\])$", "", p)
            if shorter == p:
                break
            p = shorter
        return {path: self.lines[p]} if p in self.lines else {}

    def convert(self, value: Any, typ: Any, path: str) -> Any:
        try:
            return msgspec.convert(value, typ, strict=True)
        except msgspec.ValidationError as exc:
            m = _AT.match(str(exc))
            assert m is not None
            sub = m.group("path") or ""
            self.add(f"{path}{sub}", _humane(m.group("msg")) + _hint(m.group("msg"), typ, sub))
            return None


def _humane(msg: str) -> str:
    if "matching regex" in msg:
        return "not a name: letters, digits, _ and -, starting with a letter"
    msg = msg.replace("`", "'")
    return msg[0].lower() + msg[1:] if msg else msg


def _hint(msg: str, typ: Any, sub: str) -> str:
    """What a user would look for next: the values an enum takes, the field an unknown one may be."""
    fields = {f.name: f.type for f in getattr(msgspec.inspect.type_info(typ), "fields", ())}
    unknown = re.search(r"unknown field `([^`]+)`", msg)
    if unknown and not sub:
        near = difflib.get_close_matches(unknown.group(1), list(fields), n=1)
        return f" (did you mean {near[0]!r}?)" if near else f" (fields: {', '.join(sorted(fields))})"
    if msg.startswith("Invalid enum value") and sub.startswith("."):
        t = fields.get(sub[1:])
        t = getattr(t, "type", t)  # a field with metadata
        if isinstance(t, msgspec.inspect.LiteralType):
            return f" (one of: {', '.join(map(str, t.values))})"
    return ""


_AT_FIELD = re.compile(r" - at `\$\.(?P<field>[^.\[`]+)(?P<rest>[^`]*)`")
_UNKNOWN = re.compile(r"unknown field `(?P<field>[^`]+)`")


def _salvage(value: Any, typ: type, dropped: list[tuple[str, str, str]] | None = None) -> Any:
    """What of the mapping ``value`` decodes as ``typ`` once each field that does not is left
    out, so the semantic checks can still look at the rest; None if nothing decodes.

    Each field left out goes to ``dropped`` as (field, path below the entry, what is wrong).
    """
    if not isinstance(value, dict):
        return None
    raw = dict(value)
    for _ in range(len(raw) + 1):
        try:
            return msgspec.convert(raw, typ, strict=True)
        except msgspec.ValidationError as exc:
            text = str(exc)
            at, unknown = _AT_FIELD.search(text), _UNKNOWN.search(text)
            if at is not None:  # a bad value, or an unknown key inside a field: the field goes
                field, sub = at.group("field"), f".{at.group('field')}{at.group('rest')}"
            elif unknown is not None:
                field, sub = unknown.group("field"), ""
            else:
                return None  # a required field missing, or the entry itself of the wrong type
            if field not in raw:
                return None
            del raw[field]
            if dropped is not None:
                m = _AT.match(text)
                dropped.append((field, sub, _humane(m.group("msg") if m else text) + _hint(text, typ, sub)))
    return None


def _left_out(typ: type, dropped: list[tuple[str, str, str]]) -> set[str]:
    """The fields whose values are unknown once ``dropped`` were left out: each dropped field,
    and the field an unknown one was likely meant to be (``nxet``: ``next`` is unknown too)."""
    fields = list(getattr(typ, "__struct_fields__", ()))
    out = set()
    for field, _, _ in dropped:
        out.add(field)
        if field not in fields:
            out.update(difflib.get_close_matches(field, fields, n=1))
    return out


@dataclass
class _Decoded:
    """A spec as read: the TeamSpec if nothing was wrong with its structure, else the parts that
    decoded (each bad entry with its bad fields left out) for the semantic checks."""

    spec: TeamSpec | None
    problems: list[Problem]
    lines: dict[str, int]
    partial: TeamSpec | None = None
    skip: frozenset[str] = frozenset()  # what did not decode: "start", "robots", "behaviors.<name>.<field>"


def read_spec(path: str | Path) -> tuple[TeamSpec | None, list[Problem], dict[str, int]]:
    """Decode ``path`` into a TeamSpec, collecting structural problems (no semantic checks)."""
    d = _decode(path)
    return d.spec, d.problems, d.lines


def _decode(path: str | Path) -> _Decoded:
    file = str(path)
    try:
        text = Path(path).read_text(encoding="utf-8")
    except OSError as exc:
        return _Decoded(None, [Problem(file, "", f"cannot read the file: {exc.strerror or exc}")], {})
    try:
        node = yaml.compose(text, Loader=yaml.SafeLoader)
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        return _Decoded(None, [Problem(file, where, f"not valid YAML: {getattr(exc, 'problem', exc)}")], {})
    twice: list[tuple[str, int, int]] = []
    try:
        lines = _lines(node, twice=twice)
    except RecursionError:
        return _Decoded(None, [Problem(file, "", "a YAML alias refers to a node that contains it (a loop)")], {})
    c = _Collector(file, lines)
    for key, first, again in twice:
        c.add(key, f"written twice (lines {first} and {again}); YAML would keep only the last, so remove one")
    if not isinstance(data, dict):
        c.add("", "a spec is a mapping with mission, robots, start and behaviors")
        return _Decoded(None, c.problems, lines)
    for section in ("behaviors", "facts", "configurations"):  # names are text; an empty entry is {}
        if isinstance(data.get(section), dict):
            data[section] = {str(k): ({} if v is None else v) for k, v in data[section].items()}
    fields = set(TeamSpec.__struct_fields__)
    for key in data:
        if key not in fields:
            c.add(str(key), f"unknown section (expected one of: {', '.join(sorted(fields))})")
    for key in ("mission", "robots", "start", "behaviors"):
        if key not in data:
            c.add(key, "missing (required)")
    # each section and entry on its own, so that one bad entry does not hide another
    top = {}
    for key, typ in (("mission", Name), ("start", str), ("doc", str), ("default_configuration", str)):
        if key in data:
            top[key] = c.convert(data[key], typ, key)
    skip: set[str] = set()  # the fields of entries that did not decode (left out, or at their defaults)
    robots = _convert_list(c, data.get("robots", []), RobotSpec, "robots", skip)
    behaviors = _convert_map(c, data.get("behaviors", {}), BehaviorSpec, "behaviors", skip)
    facts = _convert_map(c, data.get("facts") or {}, FactSpec, "facts", skip)
    configurations = _convert_map(c, data.get("configurations") or {}, Configuration, "configurations", skip)
    subteams = c.convert(data.get("subteams") or {}, dict[str, list[str]], "subteams")
    settings = c.convert(data.get("settings") or {}, Settings, "settings")
    salvaged = None
    if settings is None:  # the first problem is reported; the rest must not hide behind it
        dropped: list[tuple[str, str, str]] = []
        salvaged = _salvage(data.get("settings"), Settings, dropped)
        _report_rest(c, "settings", dropped)
    if not c.problems:
        try:
            return _Decoded(msgspec.convert(data, TeamSpec, strict=True), c.problems, lines)
        except msgspec.ValidationError as exc:  # should not happen after the part-wise pass
            c.add("", _humane(str(exc)))
            return _Decoded(None, c.problems, lines)
    if "robots" not in data or "behaviors" not in data or robots is None or behaviors is None:
        return _Decoded(None, c.problems, lines)  # nothing the semantic checks could stand on
    if top.get("start") is None:
        skip.add("start")
    partial = TeamSpec(
        mission=top.get("mission") or "spec",
        robots=robots,
        start=top.get("start") or "",
        behaviors=behaviors,
        subteams=subteams or {},
        facts=facts or {},
        configurations=configurations or {},
        default_configuration=top.get("default_configuration"),
        settings=settings or salvaged or Settings(),
    )
    return _Decoded(None, c.problems, lines, partial, frozenset(skip))


_PLACEHOLDER: dict[type, Any] = {  # an entry nothing of which decodes keeps its name known
    BehaviorSpec: BehaviorSpec(),
    FactSpec: FactSpec(),
    Configuration: Configuration(points={}),
}


def _convert_list(c: _Collector, value: Any, typ: type, path: str, skip: set[str]) -> list[Any] | None:
    """The entries that decode, or partly decode (see :func:`_convert_map`); None if not a list.
    An entry that loses a required field (a robot its ``id``) is left out, and ``path`` goes to
    ``skip``: the list is not whole."""
    if not isinstance(value, list):
        c.add(path, f"expected a list, got {type(value).__name__}")
        return None
    out = []
    for i, v in enumerate(value):
        item = c.convert(v, typ, f"{path}[{i}]")
        if item is None:
            dropped: list[tuple[str, str, str]] = []
            item = _salvage(v, typ, dropped)
            _report_rest(c, f"{path}[{i}]", dropped)
            skip.add(f"{path}[{i}]")
            skip.update(f"{path}[{i}].{f}" for f in _left_out(typ, dropped))
            if item is None:
                skip.add(path)
        if item is not None:
            out.append(item)
    return out


def _convert_map(c: _Collector, value: Any, typ: type, path: str, skip: set[str]) -> dict[str, Any] | None:
    """The entries that decode, or partly decode; None if not a mapping (``path`` goes to
    ``skip``). The path of an entry that did not decode, and of each field left out of it, go to
    ``skip``; an entry of which nothing decodes stands as an empty one (every field at its
    default, every field in ``skip``)."""
    if not isinstance(value, dict):
        c.add(path, f"expected a mapping, got {type(value).__name__}")
        skip.add(path)
        return None
    out = {}
    for k, v in value.items():
        item = c.convert(v, typ, f"{path}.{k}")
        if item is None:
            dropped: list[tuple[str, str, str]] = []
            item = _salvage(v, typ, dropped)
            _report_rest(c, f"{path}.{k}", dropped)
            left_out = _left_out(typ, dropped)
            if item is None:
                item = _PLACEHOLDER.get(typ)
                left_out = set(getattr(typ, "__struct_fields__", ()))
            skip.add(f"{path}.{k}")
            skip.update(f"{path}.{k}.{f}" for f in left_out)
        if item is not None:
            out[str(k)] = item
    return out


def _report_rest(c: _Collector, path: str, dropped: list[tuple[str, str, str]]) -> None:
    """Every field left out of an entry but the first, which :meth:`_Collector.convert` reported."""
    for _, sub, message in dropped[1:]:
        c.add(f"{path}{sub}", message)


def add_spec_folder_to_path(file: str) -> None:
    """Put the spec's folder on ``sys.path`` so ``module:Class`` finds the user's modules.

    It stays there: the run imports the taskwork classes again when it starts.
    """
    folder = str(Path(file).resolve().parent)
    if folder not in sys.path:
        sys.path.insert(0, folder)


def compile_graph(spec: TeamSpec) -> BehaviorGraph:
    """The kernel's graph for a checked spec (labels bound as written)."""
    out = []
    for name, b in spec.behaviors.items():
        points = {}
        for kind in POINT_KINDS:
            binding = getattr(b, kind)
            if binding is None:
                continue
            use, label = (binding, None) if isinstance(binding, str) else (binding.use, binding.label)
            points[kind] = Point(kind, use, label)
        out.append(
            Behavior(
                name=name,
                team=b.team,
                when=parse_condition(b.when) if b.when else None,
                until=parse_condition(b.until) if b.until else None,
                next=tuple(b.next),
                children=tuple(b.children),
                points=points,
                taskwork=b.taskwork,
                params=dict(b.params),
                members=b.members,
                interrupts=tuple(Interrupt(parse_condition(i.when), i.do, i.resume) for i in b.interrupts),
                subteam=b.subteam,
            )
        )
    return BehaviorGraph(out, spec.start)


def load_team(path: str | Path, configuration: str | None = None) -> Team:
    """Read, check and compile a spec; raise SpecError listing every problem."""
    from .validate import validate

    file = str(path)
    d = _decode(path)
    spec, lines = d.spec, d.lines
    if spec is None:
        problems = d.problems
        if d.partial is not None:  # the rest is checked too, so that one refusal lists everything
            add_spec_folder_to_path(file)
            problems = problems + validate(d.partial, file, lines, configuration, skip=d.skip)
        raise SpecError(_by_line(problems))
    add_spec_folder_to_path(file)
    problems = validate(spec, file, lines, configuration)
    if problems:
        raise SpecError(_by_line(problems))
    graph = compile_graph(spec)
    chosen = configuration or spec.default_configuration
    if chosen is not None:
        graph = graph.rebind(spec.configurations[chosen].points)
    return Team(spec, file, graph, chosen, Library(dict(spec.settings.timeouts)))


_LINE = re.compile(r"\(line (\d+)\)$")


def _by_line(problems: list[Problem]) -> list[Problem]:
    """Problems in the order of the file: those of no line (the whole file, a missing section)
    first, then by line; problems of one line in the order they were found."""

    def line(p: Problem) -> int:
        m = _LINE.search(p.path)
        return int(m.group(1)) if m else 0

    return sorted(problems, key=line)


def binding_of(b: BehaviorSpec, kind: str) -> Binding | None:
    """The binding at ``kind`` as a Binding (a bare name has no label)."""
    raw = getattr(b, kind)
    if raw is None:
        return None
    return Binding(use=raw) if isinstance(raw, str) else raw
