"""The fact store: declared facts, their values, and where each value came from.

A value set by this robot (sensors, taskwork) replaces the old one. A value reported by a
teammate combines with it by the fact's ``merge`` policy: ``latest`` takes it, ``max`` / ``min``
keep the larger / smaller; ``local`` ignores it (a robot's own perception, meaningless to others).
Undeclared facts and values of the wrong type are refused, and the first refusal of each name is
logged (``fact_refused``), so a typo never goes unseen.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from types import MappingProxyType

import structlog

from ..kernel import Value

__all__ = ["FactDecl", "FactStore"]

LOCAL = "local"
_log = structlog.get_logger("bite.worldmodel")


@dataclass(frozen=True, slots=True)
class FactDecl:
    """A fact's type, initial value and merge policy."""

    type: str = "number"
    initial: Value | None = None
    merge: str = "latest"


_DEFAULTS: dict[str, Value] = {"number": 0, "bool": False, "text": ""}


class FactStore:
    """Fact values (read through :attr:`view`), with provenance."""

    def __init__(self, decls: Mapping[str, FactDecl]) -> None:
        self.decls = dict(decls)
        self._values: dict[str, Value] = {
            n: d.initial if d.initial is not None else _DEFAULTS[d.type] for n, d in self.decls.items()
        }
        self._source: dict[str, str] = dict.fromkeys(self._values, LOCAL)
        self.view: Mapping[str, Value] = MappingProxyType(self._values)
        self._refused: set[str] = set()  # names already logged as refused

    def source(self, name: str) -> str:
        """``local`` or the robot that reported the current value."""
        return self._source.get(name, LOCAL)

    def set(self, name: str, value: Value, source: str = LOCAL) -> bool:
        """Record a value; True when the stored value changed."""
        decl = self.decls.get(name)
        if decl is None or not _fits(decl.type, value):
            if name not in self._refused:
                self._refused.add(name)
                why = "not declared" if decl is None else f"{value!r} is not a {decl.type}"
                _log.warning("fact_refused", fact=name, reason=why, source=source)
            return False
        old = self._values[name]
        if source != LOCAL and decl.merge == "local":
            return False
        if source != LOCAL and decl.merge in ("max", "min") and isinstance(old, (int, float)):
            assert isinstance(value, (int, float))
            value = max(old, value) if decl.merge == "max" else min(old, value)
            if value == old:
                return False
        if source == LOCAL and decl.merge in ("max", "min") and self._source[name] != LOCAL:
            assert isinstance(value, (int, float)) and isinstance(old, (int, float))
            # a teammate's report stands until this robot's own value passes it
            if (decl.merge == "max" and value < old) or (decl.merge == "min" and value > old):
                return False
        self._source[name] = source
        if old == value and type(old) is type(value):
            return False
        self._values[name] = value
        return True

    def snapshot(self, names: Iterable[str]) -> dict[str, Value]:
        """Current values of ``names``."""
        return {n: self._values[n] for n in names if n in self._values}


def _fits(kind: str, value: object) -> bool:
    if kind == "number":
        return isinstance(value, (int, float)) and not isinstance(value, bool)
    if kind == "bool":
        return isinstance(value, bool)
    return isinstance(value, str)
