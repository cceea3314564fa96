"""Semantic checks of a decoded spec; every problem is reported, none stops the others.

What is checked, each with the path of the offending entry:

- references: unknown robots in subteams, unknown behaviors in ``start``, ``next``, ``children``;
- a decomposition cycle (a behavior its own ancestor; sequential cycles are fine);
- a sequential edge between behaviors of different parents, or a chain shared by two parents;
- interactions: that each bound one loads, serves the kind of point it is bound to, sits on a team
  behavior at a real choice/allocation point, and that "interaction X uses Y" has no cycle;
- taskwork: ``module:Class`` imports (the spec's folder is on the import path), is a
  ``Taskwork`` class whose hooks are of the right kind (``async def setup/run/stop``, a plain
  ``def step``: the file and line of a wrong one), and only on atomic behaviors;
- conditions: parse, and name only declared facts; no precondition (``when``) on a chain head
  that nothing chooses (the start, or a child no sequential edge leads to: Algorithm 1 pushes
  those without a choice, so the condition would be silently ignored);
- subteam bindings: a child's ``subteam`` names a declared subteam, only on a child (of a parent
  with several children), and no robot is in the subteams of two bound siblings (it would have
  two children to run);
- interrupts: only on team behaviors; ``when`` parses and names declared facts; ``do`` is a team
  behavior that exists, is neither the interrupted behavior nor under it, and has no ``next``
  (``resume`` says what follows it);
- configurations: name existing labels with interactions of the right kind;
- facts: initial values of the declared type; settings: timeouts for known interactions.
"""

from __future__ import annotations

import difflib
import importlib
import inspect
from collections.abc import Iterable

from ..errors import ConfigError, Problem
from ..interactions import load
from ..kernel import ConditionSyntaxError, Interaction, parse_condition
from ..kernel.graph import POINT_KINDS
from .load import _Collector, binding_of
from .model import TeamSpec

__all__ = ["validate"]

RESERVED = {"team"}


def _near(word: str, options: Iterable[str]) -> str:
    """ " (did you mean 'x'?)" for the closest of ``options``, or nothing."""
    near = difflib.get_close_matches(word, list(options), n=1)
    return f" (did you mean {near[0]!r}?)" if near else ""


def _a(word: str) -> str:
    """``word`` with its indefinite article (an allocate point, a decide point)."""
    return f"{'an' if word[:1] in 'aeiou' else 'a'} {word}"


_TYPES = {"number": (int, float), "bool": (bool,), "text": (str,)}


def validate(
    spec: TeamSpec,
    file: str,
    lines: dict[str, int],
    configuration: str | None = None,
    *,
    skip: frozenset[str] = frozenset(),
) -> list[Problem]:
    """Every semantic problem of ``spec``; an empty list means it can run.

    ``skip`` names the parts of a partly decoded spec that did not decode (``start``, ``robots``,
    ``behaviors.<name>.<field>``, ...): what those would have said is unknown, so no check
    judges them by their defaults (no "add team: true" for a ``team`` that did not decode, no
    "a team needs a robot" when the robots did not, no "unknown label" while a binding did not).
    """
    c = _Collector(file, lines)
    _robots(spec, c, skip)
    _references(spec, c, skip)
    _structure(spec, c)
    _facts(spec, c, skip)
    _conditions(spec, c, skip)
    _interrupts(spec, c, skip)
    _bindings(spec, c, skip)
    if not any(k.endswith(".next") for k in skip):  # which heads are chosen is known
        _heads(spec, c)
    _taskwork(spec, c)
    _interactions(spec, c, skip)
    _configurations(spec, c, configuration, skip)
    return c.problems


def _robots(spec: TeamSpec, c: _Collector, skip: frozenset[str]) -> None:
    seen: set[str] = set()
    for i, r in enumerate(spec.robots):
        if r.id in seen:
            c.add(f"robots[{i}].id", f"robot {r.id!r} is listed twice")
        if r.id in RESERVED:
            c.add(f"robots[{i}].id", f"{r.id!r} is reserved for the whole team")
        seen.add(r.id)
        if r.driver is not None:
            _driver(r.driver, f"robots[{i}].driver", c)
    if not spec.robots and "robots" not in skip:
        c.add("robots", "a team needs at least one robot")
    for name, members in spec.subteams.items():
        if name in seen or name in RESERVED:
            c.add(f"subteams.{name}", f"subteam name {name!r} is taken by a robot or the whole team")
        for j, m in enumerate(members):
            if m not in seen and "robots" not in skip:
                c.add(f"subteams.{name}[{j}]", f"unknown robot {m!r}")


def _driver(value: object, path: str, c: _Collector) -> None:
    """A robot's ``driver:``: a registered driver, with options its own struct accepts."""
    from ..robots import DriverChoice, plugin

    try:
        choice = DriverChoice.of(value)
        found = plugin(choice.kind)
    except ConfigError as exc:
        c.add(path, str(exc).partition(" - at `")[0])
        return
    for field, message in found.problems(choice.options):
        c.add(f"{path}.{field}", message)


def _references(spec: TeamSpec, c: _Collector, skip: frozenset[str]) -> None:
    names = spec.behaviors
    if spec.start not in names and "start" not in skip:
        c.add("start", f"unknown behavior {spec.start!r}{_near(spec.start, names)}")
    for name, b in names.items():
        for field in ("next", "children"):
            for i, ref in enumerate(getattr(b, field)):
                if ref not in names:
                    c.add(f"behaviors.{name}.{field}[{i}]", f"unknown behavior {ref!r}{_near(ref, names)}")
        if b.children and b.taskwork:
            c.add(f"behaviors.{name}.taskwork", "a behavior with children is not atomic: taskwork goes on its children")


def _chain(spec: TeamSpec, head: str) -> list[str]:
    out, todo = [], [head]
    while todo:
        n = todo.pop()
        if n in out or n not in spec.behaviors:
            continue
        out.append(n)
        todo.extend(spec.behaviors[n].next)
    return out


def _structure(spec: TeamSpec, c: _Collector) -> None:
    """Parents (one each), sequential edges within one parent, and no decomposition cycle."""
    parent: dict[str, str | None] = {}
    if spec.start in spec.behaviors:
        for n in _chain(spec, spec.start):
            parent.setdefault(n, None)
    for name, b in spec.behaviors.items():
        for i, head in enumerate(b.children):
            if head not in spec.behaviors:
                continue
            if head in parent and parent[head] != name:
                where = f"a child of {parent[head]!r}" if parent[head] else "on the top-level chain"
                c.add(f"behaviors.{name}.children[{i}]", f"{head!r} is already {where}; a chain has one parent")
                continue
            for n in _chain(spec, head):
                parent.setdefault(n, name)  # a crossing edge is reported at the edge below
    for name, b in spec.behaviors.items():
        for i, nxt in enumerate(b.next):
            if nxt in spec.behaviors and name in parent and nxt in parent and parent[name] != parent[nxt]:
                c.add(
                    f"behaviors.{name}.next[{i}]",
                    f"sequential edge to {nxt!r} crosses parents ({parent[name]!r} vs {parent[nxt]!r})",
                )
    # decomposition cycle: b contains every behavior on the chains of its children
    contains = {n: {m for h in b.children for m in _chain(spec, h)} for n, b in spec.behaviors.items()}
    state: dict[str, int] = {}

    def visit(n: str, trail: list[str]) -> None:
        state[n] = 1
        for m in sorted(contains.get(n, ())):
            if state.get(m) == 1:
                cycle = [*trail[trail.index(m) :], m] if m in trail else [n, m]
                c.add(
                    f"behaviors.{m}",
                    "decomposition cycle: " + " > ".join(cycle) + " (a behavior cannot be its own ancestor)",
                )
            elif m not in state:
                visit(m, [*trail, m])
        state[n] = 2

    for n in spec.behaviors:
        if n not in state:
            visit(n, [n])


def _heads(spec: TeamSpec, c: _Collector) -> None:
    """A ``when`` is only ever judged where a sequential edge chooses the behavior (Algorithm 1, line 8)."""
    chosen = {n for b in spec.behaviors.values() for n in b.next}
    heads = {spec.start: "the start behavior"}
    for name, b in spec.behaviors.items():
        for h in b.children:
            heads.setdefault(h, f"the first behavior of a chain of {name!r}")
    for head, what in heads.items():
        spec_b = spec.behaviors.get(head)
        if spec_b is not None and spec_b.when is not None and head not in chosen:
            c.add(
                f"behaviors.{head}.when",
                f"{head!r} is {what}: it is started without a choice (Algorithm 1, lines 1-3), so this "
                "precondition would never be checked; move it to a sequential edge's target, or remove it",
            )


def _facts(spec: TeamSpec, c: _Collector, skip: frozenset[str]) -> None:
    for name, f in spec.facts.items():
        if f"facts.{name}.type" in skip:
            continue  # its type is unknown
        if f.initial is not None:
            ok = isinstance(f.initial, _TYPES[f.type]) and not (f.type == "number" and isinstance(f.initial, bool))
            if not ok:
                c.add(f"facts.{name}.initial", f"{f.initial!r} is not a {f.type}")
        if f.merge in ("max", "min") and f.type != "number":
            c.add(f"facts.{name}.merge", f"merge {f.merge!r} needs a number fact")


def _conditions(spec: TeamSpec, c: _Collector, skip: frozenset[str]) -> None:
    for name, b in spec.behaviors.items():
        for field in ("when", "until"):
            text = getattr(b, field)
            if text is None:
                continue
            try:
                cond = parse_condition(text)
            except ConditionSyntaxError as exc:
                c.add(f"behaviors.{name}.{field}", f"condition does not parse: {exc}")
                continue
            if "facts" in skip:
                continue  # the facts section did not decode: which facts exist is unknown
            for fact in sorted(cond.names - set(spec.facts)):
                known = ", ".join(sorted(spec.facts)) or "none declared"
                c.add(f"behaviors.{name}.{field}", f"unknown fact {fact!r} (facts: {known})")


def _under(spec: TeamSpec, name: str) -> set[str]:
    """Every behavior under ``name``: on the chains of its children, and under those (a cycle,
    reported elsewhere, stops the walk)."""
    seen: set[str] = set()
    todo = list(spec.behaviors[name].children) if name in spec.behaviors else []
    while todo:
        for n in _chain(spec, todo.pop()):
            if n not in seen and n in spec.behaviors:
                seen.add(n)
                todo.extend(spec.behaviors[n].children)
    return seen


def _bindings(spec: TeamSpec, c: _Collector, skip: frozenset[str]) -> None:
    parent = {h: name for name, b in spec.behaviors.items() if len(b.children) > 1 for h in b.children}
    declared = spec.subteams if "subteams" not in skip else None
    for name, b in spec.behaviors.items():
        if b.subteam is None:
            continue
        path = f"behaviors.{name}.subteam"
        if declared is not None and b.subteam not in declared:
            names = ", ".join(sorted(declared)) or "none declared"
            c.add(path, f"unknown subteam {b.subteam!r}{_near(b.subteam, declared)} (subteams: {names})")
        elif name not in parent:
            c.add(path, "only a child among several children can be bound to a subteam (it replaces their allocation)")
    if declared is None:
        return
    for name, b in spec.behaviors.items():
        bound: list[tuple[str, str]] = []
        for k in b.children:
            team = spec.behaviors[k].subteam if k in spec.behaviors else None
            if team is not None and team in declared:
                bound.append((k, team))
        if len(b.children) < 2 or not bound:
            continue
        holder: dict[str, str] = {}
        for kid, team in bound:
            for robot in declared[team]:
                other = holder.setdefault(robot, kid)
                if other != kid:
                    both = f"{other!r} and {kid!r}"
                    c.add(
                        f"behaviors.{kid}.subteam",
                        f"robot {robot!r} is in the subteams of {both}: two children of {name!r}",
                    )


def _interrupts(spec: TeamSpec, c: _Collector, skip: frozenset[str]) -> None:
    names = list(spec.behaviors)
    for name, b in spec.behaviors.items():
        if not b.interrupts:
            continue
        if not b.team and f"behaviors.{name}.team" not in skip:
            c.add(f"behaviors.{name}.interrupts", "interrupts preempt a team behavior: add 'team: true'")
        under = _under(spec, name)
        for i, it in enumerate(b.interrupts):
            path = f"behaviors.{name}.interrupts[{i}]"
            try:
                cond = parse_condition(it.when)
            except ConditionSyntaxError as exc:
                c.add(f"{path}.when", f"condition does not parse: {exc}")
            else:
                if "facts" not in skip:
                    for fact in sorted(cond.names - set(spec.facts)):
                        known = ", ".join(sorted(spec.facts)) or "none declared"
                        c.add(f"{path}.when", f"unknown fact {fact!r} (facts: {known})")
            handler = spec.behaviors.get(it.do)
            if handler is None:
                c.add(f"{path}.do", f"unknown behavior {it.do!r}{_near(it.do, names)}")
            elif it.do == name or it.do in under:
                c.add(f"{path}.do", f"{it.do!r} is {'the' if it.do == name else 'under the'} interrupted behavior")
            elif not handler.team:
                c.add(f"{path}.do", f"{it.do!r} is not a team behavior (its subteam runs it): add 'team: true'")
            elif handler.next:
                c.add(f"{path}.do", f"{it.do!r} has next behaviors; resume: {it.resume} says what follows it")


def _taskwork(spec: TeamSpec, c: _Collector) -> None:
    for name, b in spec.behaviors.items():
        if b.taskwork is None:
            continue
        path = f"behaviors.{name}.taskwork"
        module, _, attr = b.taskwork.partition(":")
        if not attr:
            c.add(path, f"{b.taskwork!r} is not of the form module:Class")
            continue
        try:
            obj = getattr(importlib.import_module(module), attr)
        except Exception as exc:  # any import-time failure of user code is a spec problem
            c.add(path, f"{b.taskwork!r} does not import: {type(exc).__name__}: {exc}")
            continue
        if not inspect.isclass(obj):
            c.add(path, f"{b.taskwork!r} is not a class")
            continue
        from ..taskwork import Taskwork, hook_problems  # user code's base class; imports the robots

        if not issubclass(obj, Taskwork):
            c.add(path, f"{b.taskwork!r} is not a Taskwork class (derive bite.Taskwork)")
            continue
        for problem in hook_problems(obj):
            c.add(path, problem)


def _interactions(spec: TeamSpec, c: _Collector, skip: frozenset[str]) -> None:
    loaded: dict[str, Interaction | None] = {}
    where: dict[str, str] = {}

    def get(name: str, path: str) -> Interaction | None:
        where.setdefault(name, path)
        if name not in loaded:
            try:
                loaded[name] = load(name)
            except LookupError as exc:
                loaded[name] = None
                c.add(path, str(exc.args[0]))
        return loaded[name]

    labels: dict[str, str] = {}
    for name, b in spec.behaviors.items():
        for kind in POINT_KINDS:
            binding = binding_of(b, kind)
            if binding is None:
                continue
            path = f"behaviors.{name}.{kind}"
            if not b.team and f"behaviors.{name}.team" not in skip:
                c.add(path, "interactions coordinate team behaviors: add 'team: true' or remove the binding")
            if kind == "decide" and len(b.next) < 2 and f"behaviors.{name}.next" not in skip:
                c.add(path, f"not a choice point: {name!r} has {len(b.next)} next behavior(s)")
            if kind == "allocate" and len(b.children) < 2 and f"behaviors.{name}.children" not in skip:
                c.add(path, f"not an allocation point: {name!r} has {len(b.children)} child(ren)")
            if binding.label is not None:
                other = labels.setdefault(binding.label, kind)
                if other != kind:
                    c.add(path, f"label {binding.label!r} is already used by a {other} point")
            it = get(binding.use, path)
            if it is not None and it.kind != kind:
                c.add(path, f"{binding.use} is {_a(it.kind)} interaction, bound here to {_a(kind)} point")
    for name, secs in spec.settings.timeouts.items():
        if secs <= 0:
            c.add(f"settings.timeouts.{name}", "a timeout must be positive")
        get(name, f"settings.timeouts.{name}")
    for name, conf in spec.configurations.items():
        for label, use in conf.points.items():
            get(use, f"configurations.{name}.points.{label}")
    _uses_cycle({n: i for n, i in loaded.items() if i is not None}, where, c)


def _uses_cycle(roots: dict[str, Interaction], where: dict[str, str], c: _Collector) -> None:
    """Recursive social interactions must be finite: no cycle in "X uses Y"."""
    state: dict[str, int] = {}

    def visit(name: str, trail: list[str]) -> None:
        state[name] = 1
        try:
            it = roots.get(name) or load(name)
        except LookupError as exc:
            c.add(where[trail[0]], f"{' > '.join(trail)}: {exc.args[0]}")
            state[name] = 2
            return
        for used in sorted(it.uses()):
            if state.get(used) == 1:
                c.add(
                    where[trail[0]],
                    "interaction cycle: " + " > ".join([*trail, used]) + " (recursive interactions must be finite)",
                )
            elif used not in state:
                visit(used, [*trail, used])
        state[name] = 2

    for name in sorted(roots):
        if name not in state:
            visit(name, [name])


def _configurations(spec: TeamSpec, c: _Collector, chosen: str | None, skip: frozenset[str]) -> None:
    # a point whose binding did not decode may carry any label
    bindings = tuple(f".{kind}" for kind in POINT_KINDS)
    labels_known = not any(k.startswith("behaviors.") and k.endswith(bindings) for k in skip)
    kinds: dict[str, str] = {}
    for b in spec.behaviors.values():
        for kind in POINT_KINDS:
            binding = binding_of(b, kind)
            if binding is not None and binding.label:
                kinds[binding.label] = kind
    for cname, conf in spec.configurations.items():
        for label, use in conf.points.items():
            path = f"configurations.{cname}.points.{label}"
            if label not in kinds:
                if labels_known:
                    c.add(path, f"no point is labelled {label!r} (labels: {', '.join(sorted(kinds)) or 'none'})")
                continue
            try:
                it = load(use)
            except LookupError:
                continue  # reported by _interactions
            if it.kind != kinds[label]:
                c.add(path, f"{use} is {_a(it.kind)} interaction, but point {label!r} is {_a(kinds[label])} point")
    for field, value in (("default_configuration", spec.default_configuration), ("--config", chosen)):
        if value is not None and value not in spec.configurations and "configurations" not in skip:
            names = ", ".join(spec.configurations) or "none"
            c.add(field, f"unknown configuration {value!r} (configurations: {names})")
