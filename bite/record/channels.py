"""The channels of a bite recording: topics, their JSON schemas, and how an event becomes a record.

A recording has one MCAP channel per kind of thing seen, each with a JSON-schema (``jsonschema``)
schema and JSON (``json``) messages, so a generic viewer (Foxglove) can open it and plot fields:

==========================  ==========================================================
``/state``                  every robot's :class:`~bite.bus.RobotState`
``/decision``               every committed :class:`~bite.bus.DecisionRecord`
``/inform``                 facts shared with a subteam (:class:`~bite.bus.Inform`)
``/protocol/<type>``        one channel per protocol message type (``s3.done``, ``s1.ballot``...)
``/membership``             a robot's liveliness token appearing (joined) or vanishing (left)
``/pose``                   ``x``, ``y``, ``heading`` of each state that carries a pose
``/fact``                   a local fact change of one robot (name, value, text, kind)
==========================  ==========================================================

Messages are flat JSON objects: the wire message's own fields (``t`` is its type tag) plus
``key`` (the Zenoh key it came on) and ``robot`` (the robot chunk of that key), so one robot's
values are picked with a filter, e.g. ``/pose{robot=="a"}.x`` in Foxglove. ``/pose`` and
``/fact`` are derived: reading a recording back yields the :class:`~bite.bus.Event` s of the
other channels only.
"""

from __future__ import annotations

from typing import Any

import msgspec

from ..bus import DecisionRecord, Event, Inform, Message, RobotState
from ..errors import RecordError

__all__ = [
    "DECISION",
    "FACT",
    "INFORM",
    "MEMBERSHIP",
    "POSE",
    "PROTOCOL",
    "STATE",
    "Envelope",
    "event_topic",
    "fact_body",
    "fact_schema",
    "fact_value",
    "membership_schema",
    "message_schema",
    "pose_schema",
    "tag_of",
    "topic_of",
]

STATE = "/state"
DECISION = "/decision"
INFORM = "/inform"
PROTOCOL = "/protocol/"
MEMBERSHIP = "/membership"
POSE = "/pose"
FACT = "/fact"

_FIXED = {RobotState: STATE, DecisionRecord: DECISION, Inform: INFORM}
_ENVELOPE = {"key": {"type": "string"}, "robot": {"type": "string"}}


class Envelope(msgspec.Struct, frozen=True):
    """The fields every recorded message carries besides the wire message's own."""

    key: str = ""
    robot: str = ""
    event: str = ""  # membership only: joined | left


def tag_of(message_type: type[Message]) -> str:
    """The wire type tag of a message type (``state``, ``s3.done``...)."""
    return str(message_type.__struct_config__.tag)


def topic_of(message: Message) -> str:
    """The channel topic a wire message is recorded on."""
    t = type(message)
    return _FIXED.get(t) or PROTOCOL + tag_of(t)


def message_schema(message_type: type[Message]) -> dict[str, Any]:
    """The JSON schema of one recorded wire message: its own fields plus ``key`` and ``robot``.

    The schema is self-contained (no ``$ref``) and gives every field one ``type``: viewers build
    their field lists from it and handle references and unions unevenly (see :func:`_typed`).
    """
    clash = set(_ENVELOPE).intersection(message_type.__struct_fields__)
    if clash:
        raise RecordError(f"{message_type.__name__} has field(s) {sorted(clash)} that recordings reserve")
    root = msgspec.json.schema(message_type)
    schema: dict[str, Any] = _typed(_inline(root, root.get("$defs", {})))
    schema["properties"] = {**schema["properties"], **_ENVELOPE}
    schema["required"] = [*schema.get("required", ()), "key", "robot"]
    return schema


def membership_schema() -> dict[str, Any]:
    """The JSON schema of ``/membership``."""
    return _object(
        "Membership",
        "A robot's liveliness token appeared (joined) or vanished (left).",
        {**_ENVELOPE, "event": {"enum": ["joined", "left"], "type": "string"}},
    )


def pose_schema() -> dict[str, Any]:
    """The JSON schema of ``/pose`` (mm and radians, in the world frame)."""
    number = {"type": "number"}
    return _object(
        "Pose",
        "A robot's pose as it published it in its state.",
        {"robot": {"type": "string"}, "x": number, "y": number, "heading": number},
    )


def fact_schema() -> dict[str, Any]:
    """The JSON schema of ``/fact``: ``value`` is numeric (plottable), ``text`` the value as written."""
    return _object(
        "Fact",
        "A fact of one robot's world model changed locally. value: the number (true is 1, a string 0);"
        " text: the value as text; kind: integer, number, boolean or string.",
        {
            "robot": {"type": "string"},
            "name": {"type": "string"},
            "value": {"type": "number"},
            "text": {"type": "string"},
            "kind": {"enum": ["integer", "number", "boolean", "string"], "type": "string"},
        },
    )


def fact_body(robot: str, name: str, value: float | int | bool | str) -> dict[str, Any]:
    """The ``/fact`` message of one change."""
    if isinstance(value, bool):
        return {"robot": robot, "name": name, "value": float(value), "text": str(value).lower(), "kind": "boolean"}
    if isinstance(value, int):
        return {"robot": robot, "name": name, "value": float(value), "text": str(value), "kind": "integer"}
    if isinstance(value, float):
        return {"robot": robot, "name": name, "value": value, "text": repr(value), "kind": "number"}
    return {"robot": robot, "name": name, "value": 0.0, "text": str(value), "kind": "string"}


def fact_value(kind: str, value: float, text: str) -> float | int | bool | str:
    """The value a ``/fact`` message stands for (the inverse of :func:`fact_body`)."""
    if kind == "boolean":
        return text == "true"
    if kind == "integer":
        return int(text)
    if kind == "number":
        return value
    return text


def _object(title: str, description: str, properties: dict[str, Any]) -> dict[str, Any]:
    return {
        "title": title,
        "description": description,
        "type": "object",
        "properties": properties,
        "required": list(properties),
    }


def _inline(node: Any, defs: dict[str, Any], depth: int = 0) -> Any:
    """``node`` with every ``#/$defs/...`` reference replaced by its definition."""
    if depth > 32:
        raise RecordError("message schema nests too deeply (a recursive type?)")
    if isinstance(node, dict):
        ref = node.get("$ref")
        if isinstance(ref, str) and ref.startswith("#/$defs/"):
            return _inline(defs[ref.removeprefix("#/$defs/")], defs, depth + 1)
        return {k: _inline(v, defs, depth + 1) for k, v in node.items() if k != "$defs"}
    if isinstance(node, list):
        return [_inline(v, defs, depth + 1) for v in node]
    return node


_JSON_TYPES = ((bool, "boolean"), (int, "integer"), (float, "number"), (str, "string"))


def _typed(node: Any) -> Any:
    """``node`` with one ``type`` on every field, for viewers that read no unions.

    A tag (``enum`` without a type) gets its values' type; "this or null" becomes "this"; a map
    whose values may be of several types (an Inform's facts) keeps ``type: object`` only.
    """
    if isinstance(node, list):
        return [_typed(v) for v in node]
    if not isinstance(node, dict):
        return node
    node = {k: _typed(v) for k, v in node.items()}
    if "type" not in node and isinstance(node.get("enum"), list) and node["enum"]:
        first = node["enum"][0]
        node["type"] = next((name for py, name in _JSON_TYPES if isinstance(first, py)), "string")
    if "type" not in node and isinstance(node.get("anyOf"), list):
        options = [o for o in node["anyOf"] if not (isinstance(o, dict) and o.get("type") == "null")]
        if len(options) == 1 and isinstance(options[0], dict):
            rest = {k: v for k, v in node.items() if k != "anyOf"}
            node = {**options[0], **rest}
    extra = node.get("additionalProperties")
    if isinstance(extra, dict) and "type" not in extra:
        del node["additionalProperties"]
    return node


def event_topic(event: Event) -> str:
    """The topic an event is recorded on."""
    if event.message is None:
        return MEMBERSHIP
    return topic_of(event.message)
