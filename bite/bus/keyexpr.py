"""The key-expression scheme, in one place.

::

    bite/<mission>/alive/<robot>                                liveliness token per agent
    bite/<mission>/team/<subteam>/<instance>/<step>/<robot>     traffic of one decision instance
    bite/<mission>/team/<subteam>/inform/<robot>                world-model facts for a subteam
    bite/<mission>/robot/<robot>/state                          stack and status, for monitors
    bite/<mission>/robot/<robot>/decision                       what the robot committed, per instance

A robot only publishes under keys whose robot chunk is its own id, so a router ACL can keep robot
``a`` from speaking for robot ``b``; receivers also drop messages whose sender field disagrees with
the key. Chunks are made canonical: characters zenoh reserves (``* $ ? #``) and ``/`` inside a
chunk are replaced, so every key built here is valid.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

__all__ = ["Keys", "TeamKey", "chunk"]

_BAD = re.compile(r"[^A-Za-z0-9_.+~=@:-]")


def chunk(text: str) -> str:
    """``text`` made into one valid key chunk."""
    out = _BAD.sub("-", text)
    return out or "-"


@dataclass(frozen=True, slots=True)
class TeamKey:
    """A parsed ``team/...`` key."""

    subteam: str
    instance: str  # "inform" for world-model traffic
    step: str
    robot: str


@dataclass(frozen=True)
class Keys:
    """Builds and parses the keys of one mission."""

    mission: str

    @property
    def root(self) -> str:
        """``bite/<mission>``."""
        return f"bite/{chunk(self.mission)}"

    def alive(self, robot: str) -> str:
        """The liveliness token of ``robot``."""
        return f"{self.root}/alive/{chunk(robot)}"

    def alive_all(self) -> str:
        """Every robot's liveliness token."""
        return f"{self.root}/alive/*"

    def step(self, subteam: str, instance: str, step: str, robot: str) -> str:
        """A protocol message of ``instance`` sent by ``robot``."""
        return f"{self.root}/team/{chunk(subteam)}/{chunk(instance)}/{chunk(step)}/{chunk(robot)}"

    def inform(self, subteam: str, robot: str) -> str:
        """World-model facts sent by ``robot`` to ``subteam``."""
        return f"{self.root}/team/{chunk(subteam)}/inform/{chunk(robot)}"

    def team_all(self) -> str:
        """Everything under ``team/`` (one subscription per agent, dispatched in-process)."""
        return f"{self.root}/team/**"

    def state(self, robot: str) -> str:
        """The state of ``robot`` for monitors."""
        return f"{self.root}/robot/{chunk(robot)}/state"

    def decision(self, robot: str) -> str:
        """The decision records of ``robot`` (one message per committed instance)."""
        return f"{self.root}/robot/{chunk(robot)}/decision"

    def decision_all(self) -> str:
        """Every robot's decision records."""
        return f"{self.root}/robot/*/decision"

    def state_all(self) -> str:
        """Every robot's state."""
        return f"{self.root}/robot/*/state"

    def parse_team(self, key: str) -> TeamKey | None:
        """Split a ``team/`` key; None if it does not have the scheme's shape."""
        prefix = f"{self.root}/team/"
        if not key.startswith(prefix):
            return None
        parts = key[len(prefix) :].split("/")
        if len(parts) == 3 and parts[1] == "inform":
            return TeamKey(parts[0], "inform", "inform", parts[2])
        if len(parts) == 4:
            return TeamKey(parts[0], parts[1], parts[2], parts[3])
        return None

    def robot_of(self, key: str) -> str | None:
        """The robot chunk of an ``alive`` or ``robot`` key."""
        parts = key.split("/")
        if len(parts) >= 4 and parts[2] == "alive":
            return parts[3]
        if len(parts) >= 5 and parts[2] == "robot":
            return parts[3]
        return None
