"""The fact store: declared facts, their values, and where each value came from.

A value set by this robot (sensors, taskwork) replaces the old one. A value reported by a
teammate combines with it by the fact's ``merge`` policy: ``latest`` takes it, ``max`` / ``min``
keep the larger / smaller; ``local`` ignores it (a robot's own perception, meaningless to others).
Undeclared facts are refused (counted) so a typo never goes unseen.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from types import MappingProxyType

from ..kernel import Value

__all__ = ["FactDecl", "FactStore"]

LOCAL = "local"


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
        self.refused = 0

    def source(self, name: str) -> str:
        """``local`` or the robot that reported the current value."""
        return self._source.get(name, LOCAL)

    def set(self, name: str, value: Value, source: str = LOCAL) -> bool:
        """Record a value; True when the stored value changed."""
        decl = self.decls.get(name)
        if decl is None or not _fits(decl.type, value):
            self.refused += 1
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
