"""The team spec: format (:mod:`.model`), loading and checking (:func:`load_team`), JSON Schema."""

from __future__ import annotations

import json
from typing import Any

import msgspec

from .load import Team, compile_graph, load_team, read_spec
from .model import BehaviorSpec, Binding, Configuration, FactSpec, RobotSpec, Settings, TeamSpec

__all__ = [
    "BehaviorSpec",
    "Binding",
    "Configuration",
    "FactSpec",
    "RobotSpec",
    "Settings",
    "Team",
    "TeamSpec",
    "compile_graph",
    "json_schema",
    "load_team",
    "read_spec",
]


def json_schema() -> dict[str, Any]:
    """The JSON Schema of a spec file (draft 2020-12), for editors."""
    schema = msgspec.json.schema(TeamSpec)
    schema["$schema"] = "https://json-schema.org/draft/2020-12/schema"
    schema["title"] = "bite team spec"
    out: dict[str, Any] = json.loads(json.dumps(schema))
    return out
