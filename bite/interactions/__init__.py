"""The library of social interaction behaviors, and how a spec names them.

A name is either a built-in (``SF1``-``SF9``, ``S1``-``S3``: the paper's Table I and Fig. 1-c)
or ``package.module:ATTRIBUTE`` for a protocol of your own: an :class:`~bite.kernel.Interaction`
defined in your package (the helpers to write one, from :mod:`.base`, are re-exported here).
Adding a built-in is one new module here exposing ``INTERACTION``, and one line in ``BUILTIN``.

Loading a protocol imports its module, and so builds (and checks) its :class:`Interaction`: a
declaration mistake surfaces here as a :class:`LookupError` carrying the
:class:`~bite.errors.ProtocolError`'s text, with the file and line of the declaration, which
``bite check`` reports at the spec entry that names the protocol.
"""

from __future__ import annotations

import importlib
import traceback
from dataclasses import replace

from ..kernel import Interaction, ProtocolError
from .base import (
    Shared,
    allocate_by_exchange,
    chain,
    exchange,
    node,
    receive_from,
    receive_one,
    role_holder,
    roles,
    single_step,
)

__all__ = [
    "BUILTIN",
    "Library",
    "Shared",
    "allocate_by_exchange",
    "chain",
    "exchange",
    "load",
    "load_builtins",
    "node",
    "receive_from",
    "receive_one",
    "role_holder",
    "roles",
    "single_step",
]

BUILTIN: dict[str, str] = {
    "SF1": "bite.interactions.sf1",
    "SF2": "bite.interactions.sf2",
    "SF3": "bite.interactions.sf3",
    "SF4": "bite.interactions.sf4",
    "SF5": "bite.interactions.sf5",
    "SF6": "bite.interactions.sf6",
    "SF7": "bite.interactions.sf7",
    "SF8": "bite.interactions.sf8",
    "SF9": "bite.interactions.sf9",
    "S1": "bite.interactions.s1",
    "S2": "bite.interactions.s2",
    "S3": "bite.interactions.s3",
}


def load(name: str) -> Interaction:
    """The interaction called ``name``; LookupError saying why when it cannot be loaded.

    Why is one of: the name is unknown, its module does not import (any exception raised by the
    user's module counts, with the file and line it came from), the protocol is declared wrongly
    (its ProtocolError), or the attribute is not an Interaction.
    """
    if name in BUILTIN:
        module, attr = BUILTIN[name], "INTERACTION"
    elif ":" in name:
        module, attr = name.split(":", 1)
    else:
        known = ", ".join(BUILTIN)
        raise LookupError(f"unknown interaction {name!r} (built-in: {known}; or module:ATTRIBUTE)")
    try:
        obj = getattr(importlib.import_module(module), attr)
    except ProtocolError as exc:
        raise LookupError(f"interaction {name!r} does not build: {exc}") from None
    except (ImportError, AttributeError) as exc:
        raise LookupError(f"interaction {name!r} does not import: {exc}") from None
    except Exception as exc:  # any import-time failure of the user's module is reported, not raised
        raise LookupError(f"interaction {name!r} does not import: {_origin(exc)}{type(exc).__name__}: {exc}") from None
    if not isinstance(obj, Interaction):
        raise LookupError(f"{name!r} is a {type(obj).__name__}, not an Interaction")
    return obj


def _origin(exc: BaseException) -> str:
    """``file:line: `` of the innermost frame that raised ``exc``."""
    frames = traceback.extract_tb(exc.__traceback__)
    return f"{frames[-1].filename}:{frames[-1].lineno}: " if frames else ""


def load_builtins() -> None:
    """Import every built-in protocol, so that all their message types are registered.

    (Importing this package alone loads none of them: a process that only watches or reads a
    mission, a tap or a recording, calls this to decode every built-in message.)
    """
    for module in BUILTIN.values():
        importlib.import_module(module)


class Library:
    """Resolves names to interactions once each, with per-spec timeout overrides."""

    def __init__(self, timeouts: dict[str, float] | None = None) -> None:
        self._timeouts = timeouts or {}
        self._cache: dict[str, Interaction] = {}

    def __call__(self, name: str) -> Interaction:
        if name not in self._cache:
            it = load(name)
            t = self._timeouts.get(name, self._timeouts.get(it.name))
            self._cache[name] = replace(it, timeout=t) if t is not None else it
        return self._cache[name]
