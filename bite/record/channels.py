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
``/fact``                   a local fact change of one robot (name, value)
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
    "fact_schema",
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

    The schema is self-contained (no ``$ref``), since viewers resolve references unevenly.
    """
    clash = set(_ENVELOPE).intersection(message_type.__struct_fields__)
    if clash:
        raise RecordError(f"{message_type.__name__} has field(s) {sorted(clash)} that recordings reserve")
    root = msgspec.json.schema(message_type)
    schema: dict[str, Any] = _inline(root, root.get("$defs", {}))
    schema["properties"] = {**schema["properties"], **_ENVELOPE}
    schema["required"] = [*schema.get("required", ()), "key", "robot"]
    return schema


def membership_schema() -> dict[str, Any]:
    """The JSON schema of ``/membership``."""
    return _object(
        "Membership",
        "A robot's liveliness token appeared (joined) or vanished (left).",
        {**_ENVELOPE, "event": {"enum": ["joined", "left"]}},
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
    """The JSON schema of ``/fact``."""
    value = {"anyOf": [{"type": "number"}, {"type": "boolean"}, {"type": "string"}]}
    return _object(
        "Fact",
        "A fact of one robot's world model changed locally.",
        {"robot": {"type": "string"}, "name": {"type": "string"}, "value": value},
    )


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


def event_topic(event: Event) -> str:
    """The topic an event is recorded on."""
    if event.message is None:
        return MEMBERSHIP
    return topic_of(event.message)
