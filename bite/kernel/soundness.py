"""The checks an :class:`~bite.kernel.interaction.Interaction` passes when it is built.

A protocol links its graph, its step classes and its state by name and by type. Each link is
checked here, once, when the protocol is declared (so at import time), and every mistake is
listed in one :class:`~bite.kernel.errors.ProtocolError` that names the protocol, the node and
the step, with the file and line of the declaration:

- the point kind is one the kernel knows, and the timeout is positive;
- every ``next`` and ``children`` edge of the graph leads to a node of the graph;
- every atomic node (no children) has a step; a node with children runs them, allocated by the
  point bound on it (or by ids), so it needs no step and must not have one;
- every step names a node of the graph, and is a step class;
- a bound ``decide`` point has at least two next nodes, a bound ``allocate`` point two children;
- the protocol's ``state`` makes an object of the type each step declares (``Step[Votes]``).
"""

from __future__ import annotations

import difflib
import sys
from collections.abc import Callable, Mapping
from pathlib import Path
from types import FrameType
from typing import Any, get_args, get_origin

from .errors import ProtocolError
from .graph import POINT_KINDS, BehaviorGraph

__all__ = ["check_interaction", "declared_at", "declared_state"]

_BITE = Path(__file__).resolve().parent.parent
_KERNEL = Path(__file__).resolve().parent


def check_interaction(
    name: str,
    kind: str,
    graph: BehaviorGraph,
    steps: Mapping[str, type],
    state: Callable[[], object],
    timeout: float,
    step_base: type,
) -> None:
    """Raise ProtocolError listing every mistake in the declaration of protocol ``name``."""
    problems: list[tuple[str, str, str]] = []  # (node, step, message)

    def bad(node: str, step: str, message: str) -> None:
        problems.append((node, step, message))

    if kind not in POINT_KINDS:
        bad("", "", f"kind {kind!r} is not a point kind ({', '.join(POINT_KINDS)})")
    if not timeout > 0:
        bad("", "", f"timeout {timeout!r} must be positive")
    nodes = graph.behaviors
    for b in nodes.values():
        for edge in ("next", "children"):
            for ref in getattr(b, edge):
                if ref not in nodes:
                    bad(b.name, "", f"node {b.name!r} lists {ref!r} in {edge}, which is not a node{_near(ref, nodes)}")
        for point_kind in b.points:
            if point_kind == "decide" and len(b.next) < 2:
                bad(b.name, "", f"node {b.name!r} binds a decide point but has {len(b.next)} next node(s)")
            if point_kind == "allocate" and len(b.children) < 2:
                bad(b.name, "", f"node {b.name!r} binds an allocate point but has {len(b.children)} child(ren)")
    for b in nodes.values():
        if b.atomic and b.name not in steps:
            bad(b.name, "", f"node {b.name!r} has neither a step nor children to run")
    probe: object = None
    try:
        probe = state()
    except Exception as exc:  # the user's state factory: report it, do not crash the import
        bad("", "", f"its state factory {_name(state)} raised {type(exc).__name__}: {exc}")
    for key, cls in steps.items():
        label = f"{key!r} ({_name(cls)})"
        if key not in nodes:
            bad("", key, f"step {label} names no node of the graph{_near(key, nodes)}")
        elif not nodes[key].atomic:
            bad(key, key, f"step {label} is bound to node {key!r}, which has children, so it would never run")
        if not (isinstance(cls, type) and issubclass(cls, step_base)):
            bad(key if key in nodes else "", key, f"step {label} is not a Step class")
            continue
        wanted = declared_state(cls, step_base)
        if wanted is not None and probe is not None and not isinstance(probe, wanted):
            bad(
                key if key in nodes else "",
                key,
                f"step {label} works on {wanted.__name__} but the protocol's state is "
                f"{type(probe).__name__} (pass state={wanted.__name__})",
            )
    if problems:
        file, line = declared_at()
        node, step, _ = problems[0]
        text = "; ".join(m for _, _, m in problems)
        raise ProtocolError(f"protocol {name!r}: {text}", protocol=name, node=node, step=step, file=file, line=line)


def declared_state(cls: type, step_base: type) -> type | None:
    """The state class a step class declares through ``Step[State]`` (None if it declares none)."""
    for klass in cls.__mro__:
        for base in getattr(klass, "__orig_bases__", ()):
            origin = get_origin(base)
            if isinstance(origin, type) and issubclass(origin, step_base):
                args = get_args(base)
                if not args:
                    return None
                t: Any = get_origin(args[0]) or args[0]
                return t if isinstance(t, type) and t is not object else None
    return None


def declared_at() -> tuple[str, int]:
    """The file and line that declared the protocol being built.

    That is the first caller outside the kernel which is either user code or a module of bite
    itself at its top level; helpers that build protocols for their callers are skipped.
    """
    frame: FrameType | None = sys._getframe(1)
    while frame is not None:
        file = frame.f_code.co_filename
        if not file.startswith("<"):
            path = Path(file).resolve()
            outside_kernel = not path.is_relative_to(_KERNEL)
            user = not path.is_relative_to(_BITE)
            if outside_kernel and (user or frame.f_code.co_name == "<module>"):
                return file, frame.f_lineno
        frame = frame.f_back
    return "", 0


def _near(word: str, choices: Mapping[str, object]) -> str:
    close = difflib.get_close_matches(word, list(choices), n=1)
    return f" (did you mean {close[0]!r}?)" if close else ""


def _name(obj: object) -> str:
    return getattr(obj, "__qualname__", None) or type(obj).__name__
