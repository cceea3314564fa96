"""Reading a spec file: YAML → typed structures → checked → a :class:`Team` ready to run.

Every problem is collected before anything is refused: each section and each entry is decoded on
its own, so one bad behavior does not hide another, then the semantic checks of
:mod:`bite.spec.validate` run over what decoded. :class:`~bite.errors.SpecError` carries them all,
each with the file, the path inside it (``behaviors.walk.children[2]``) and the line.
"""

from __future__ import annotations

import re
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import msgspec
import yaml

from ..errors import Problem, SpecError
from ..interactions import Library
from ..kernel import Behavior, BehaviorGraph, Point, TeamHierarchy, parse_condition
from ..kernel.graph import POINT_KINDS
from .model import BehaviorSpec, Binding, Configuration, FactSpec, Name, RobotSpec, Settings, TeamSpec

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


def _lines(node: yaml.Node | None, prefix: str = "", out: dict[str, int] | None = None) -> dict[str, int]:
    out = {} if out is None else out
    if node is None:
        return out
    if prefix:
        out.setdefault(prefix, node.start_mark.line + 1)
    if isinstance(node, yaml.MappingNode):
        for k, v in node.value:
            key = f"{prefix}.{k.value}" if prefix else str(k.value)
            out.setdefault(key, k.start_mark.line + 1)
            _lines(v, key, out)
    elif isinstance(node, yaml.SequenceNode):
        for i, v in enumerate(node.value):
            _lines(v, f"{prefix}[{i}]", out)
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
            self.add(f"{path}{sub}", _humane(m.group("msg")))
            return None


def _humane(msg: str) -> str:
    msg = msg.replace("`", "'")
    return msg[0].lower() + msg[1:] if msg else msg


def read_spec(path: str | Path) -> tuple[TeamSpec | None, list[Problem], dict[str, int]]:
    """Decode ``path`` into a TeamSpec, collecting structural problems (no semantic checks)."""
    file = str(path)
    try:
        text = Path(path).read_text(encoding="utf-8")
    except OSError as exc:
        return None, [Problem(file, "", f"cannot read the file: {exc.strerror or exc}")], {}
    try:
        node = yaml.compose(text, Loader=yaml.SafeLoader)
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        return None, [Problem(file, where, f"not valid YAML: {getattr(exc, 'problem', exc)}")], {}
    lines = _lines(node)
    c = _Collector(file, lines)
    if not isinstance(data, dict):
        c.add("", "a spec is a mapping with mission, robots, start and behaviors")
        return None, c.problems, lines
    fields = set(TeamSpec.__struct_fields__)
    for key in data:
        if key not in fields:
            c.add(str(key), f"unknown section (expected one of: {', '.join(sorted(fields))})")
    for key in ("mission", "robots", "start", "behaviors"):
        if key not in data:
            c.add(key, "missing (required)")
    # each section and entry on its own, so that one bad entry does not hide another
    for key, typ in (("mission", Name), ("start", str), ("doc", str), ("default_configuration", str)):
        if key in data:
            c.convert(data[key], typ, key)
    _convert_list(c, data.get("robots", []), RobotSpec, "robots")
    _convert_map(c, data.get("behaviors", {}), BehaviorSpec, "behaviors")
    _convert_map(c, data.get("facts") or {}, FactSpec, "facts")
    _convert_map(c, data.get("configurations") or {}, Configuration, "configurations")
    c.convert(data.get("subteams") or {}, dict[str, list[str]], "subteams")
    c.convert(data.get("settings") or {}, Settings, "settings")
    if c.problems:
        return None, c.problems, lines
    try:
        spec = msgspec.convert(data, TeamSpec, strict=True)
    except msgspec.ValidationError as exc:  # should not happen after the part-wise pass
        c.add("", _humane(str(exc)))
        return None, c.problems, lines
    return spec, c.problems, lines


def _convert_list(c: _Collector, value: Any, typ: type, path: str) -> list[Any]:
    if not isinstance(value, list):
        c.add(path, f"expected a list, got {type(value).__name__}")
        return []
    return [c.convert(v, typ, f"{path}[{i}]") for i, v in enumerate(value)]


def _convert_map(c: _Collector, value: Any, typ: type, path: str) -> dict[str, Any]:
    if not isinstance(value, dict):
        c.add(path, f"expected a mapping, got {type(value).__name__}")
        return {}
    out = {}
    for k, v in value.items():
        item = c.convert(v if v is not None else {}, typ, f"{path}.{k}")
        if item is not None:
            out[str(k)] = item
    return out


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
            )
        )
    return BehaviorGraph(out, spec.start)


def load_team(path: str | Path, configuration: str | None = None) -> Team:
    """Read, check and compile a spec; raise SpecError listing every problem."""
    from .validate import validate

    file = str(path)
    spec, problems, lines = read_spec(path)
    if spec is None:
        raise SpecError(problems)
    add_spec_folder_to_path(file)
    problems = validate(spec, file, lines, configuration)
    if problems:
        raise SpecError(problems)
    graph = compile_graph(spec)
    chosen = configuration or spec.default_configuration
    if chosen is not None:
        graph = graph.rebind(spec.configurations[chosen].points)
    return Team(spec, file, graph, chosen, Library(dict(spec.settings.timeouts)))


def binding_of(b: BehaviorSpec, kind: str) -> Binding | None:
    """The binding at ``kind`` as a Binding (a bare name has no label)."""
    raw = getattr(b, kind)
    if raw is None:
        return None
    return Binding(use=raw) if isinstance(raw, str) else raw
