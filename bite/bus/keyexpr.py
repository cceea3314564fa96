"""The key-expression scheme, in one place.

::

    bite/<mission>/alive/<robot>                                liveliness token per agent
    bite/<mission>/team/<subteam>/<instance>/<step>/<robot>     traffic of one decision instance
                                                                (and an interrupt's alarm and acks:
                                                                <instance> <path>~interrupt, <step>
                                                                alarm or ack)
    bite/<mission>/team/<subteam>/to/<to>/<instance>/<step>/<robot>
                                                                the same, meant for member <to> only
    bite/<mission>/team/<subteam>/inform/<robot>                world-model facts for a subteam
    bite/<mission>/robot/<robot>/state                          stack and status, for monitors
    bite/<mission>/robot/<robot>/decision                       what the robot committed, per instance

A robot only publishes under keys whose robot chunk is its own id, so a router ACL can keep robot
``a`` from speaking for robot ``b``; receivers also drop messages whose sender field disagrees with
the key. A message meant for one member (a ballot to its caller, a bid to the auctioneer, an
acknowledgement) goes to that member's *inbox* under the point's subteam: only ``<to>`` subscribes
to it (and the lab ACL forwards it to ``<to>`` alone), so the other members never receive or decode
it. Each key shape is written once, as a template below: the keys the bus uses and the key
expressions a lab ACL allows (:meth:`Keys.published_by`, :meth:`Keys.subscriptions`) are both
made from them, so changing the scheme cannot silently break a deployment's ACL. Chunks are made
canonical: characters zenoh reserves (``* $ ? #``) and ``/`` inside a chunk are replaced, so every
key built here is valid.
"""

from __future__ import annotations

import functools
import re
from dataclasses import dataclass

__all__ = ["Keys", "TeamKey", "chunk"]

_BAD = re.compile(r"[^A-Za-z0-9_.+~=@:-]")


@functools.lru_cache(maxsize=8192)
def chunk(text: str) -> str:
    """``text`` made into one valid key chunk (memoized: ids, tags and instances recur on every message)."""
    out = _BAD.sub("-", text)
    return out or "-"


@dataclass(frozen=True, slots=True)
class TeamKey:
    """A parsed ``team/...`` key."""

    subteam: str
    instance: str  # "inform" for world-model traffic
    step: str
    robot: str
    to: str = ""  # the recipient of an inbox message ("" when sent to the whole subteam)


# the scheme, once: every key and every ACL key expression is made from these
_ALIVE = "{root}/alive/{robot}"
_STEP = "{root}/team/{subteam}/{instance}/{step}/{robot}"
_INBOX = "{root}/team/{subteam}/to/{to}/{instance}/{step}/{robot}"
_INFORM = "{root}/team/{subteam}/inform/{robot}"
_STATE = "{root}/robot/{robot}/state"
_DECISION = "{root}/robot/{robot}/decision"
_TEAM_ALL = "{root}/team/**"


@dataclass(frozen=True)
class Keys:
    """Builds and parses the keys of one mission."""

    mission: str

    @functools.cached_property
    def root(self) -> str:
        """``bite/<mission>`` (made once: every key and every parse uses it)."""
        return f"bite/{chunk(self.mission)}"

    @functools.cached_property
    def _team_prefix(self) -> str:
        return f"{self.root}/team/"

    def mission_all(self) -> str:
        """Every key of the mission."""
        return f"{self.root}/**"

    def alive(self, robot: str) -> str:
        """The liveliness token of ``robot``."""
        return _ALIVE.format(root=self.root, robot=chunk(robot))

    def claim(self, robot: str, mark: str) -> str:
        """The claim of one session to be ``robot`` (see :mod:`bite.bus.claim`)."""
        return _ALIVE.format(root=self.root, robot=chunk(robot)) + f"/{chunk(mark)}"

    def claims(self, robot: str) -> str:
        """Every session's claim to be ``robot``."""
        return _ALIVE.format(root=self.root, robot=chunk(robot)) + "/*"

    def alive_all(self) -> str:
        """Every robot's liveliness token."""
        return _ALIVE.format(root=self.root, robot="*")

    def step(self, subteam: str, instance: str, step: str, robot: str) -> str:
        """A protocol message of ``instance`` sent by ``robot``."""
        return _STEP.format(
            root=self.root, subteam=chunk(subteam), instance=chunk(instance), step=chunk(step), robot=chunk(robot)
        )

    def alarm(self, subteam: str, instance: str, robot: str, *, ack: bool = False) -> str:
        """An interrupt's alarm (or a member's acknowledgement) sent by ``robot`` to ``subteam``:
        a step key, so every agent already hears it and a lab ACL already allows it."""
        return self.step(subteam, instance, "ack" if ack else "alarm", robot)

    def inbox(self, subteam: str, to: str, instance: str, step: str, robot: str) -> str:
        """A protocol message of ``instance`` sent by ``robot`` to member ``to`` only."""
        return _INBOX.format(
            root=self.root,
            subteam=chunk(subteam),
            to=chunk(to),
            instance=chunk(instance),
            step=chunk(step),
            robot=chunk(robot),
        )

    def inform(self, subteam: str, robot: str) -> str:
        """World-model facts sent by ``robot`` to ``subteam``."""
        return _INFORM.format(root=self.root, subteam=chunk(subteam), robot=chunk(robot))

    def team_all(self) -> str:
        """Everything under ``team/`` (what a monitor hears; an agent hears less: see :meth:`heard_by`)."""
        return _TEAM_ALL.format(root=self.root)

    def heard_by(self, robot: str) -> tuple[str, ...]:
        """The team traffic ``robot`` subscribes to: what is sent to all, and its own inbox."""
        return (
            _STEP.format(root=self.root, subteam="*", instance="*", step="*", robot="*"),
            _INFORM.format(root=self.root, subteam="*", robot="*"),
            _INBOX.format(root=self.root, subteam="*", to=chunk(robot), instance="*", step="*", robot="*"),
        )

    def state(self, robot: str) -> str:
        """The state of ``robot`` for monitors."""
        return _STATE.format(root=self.root, robot=chunk(robot))

    def decision(self, robot: str) -> str:
        """The decision records of ``robot`` (one message per committed instance)."""
        return _DECISION.format(root=self.root, robot=chunk(robot))

    def decision_all(self) -> str:
        """Every robot's decision records."""
        return _DECISION.format(root=self.root, robot="*")

    def state_all(self) -> str:
        """Every robot's state."""
        return _STATE.format(root=self.root, robot="*")

    def published_by(self, robot: str) -> tuple[str, ...]:
        """Key expressions covering every key ``robot`` publishes data under (for an ACL)."""
        r = chunk(robot)
        return (
            _STEP.format(root=self.root, subteam="*", instance="*", step="*", robot=r),
            _INBOX.format(root=self.root, subteam="*", to="*", instance="*", step="*", robot=r),
            _INFORM.format(root=self.root, subteam="*", robot=r),
            _STATE.format(root=self.root, robot=r),
            _DECISION.format(root=self.root, robot=r),
        )

    def subscriptions(self, robot: str | None = None) -> tuple[str, ...]:
        """What an agent subscribes to: its team's traffic, every robot's state, liveliness.

        With ``robot``, exactly what that robot's bus declares (team traffic sent to all and its
        own inbox: :meth:`heard_by`); without, what a monitor declares (all team traffic).
        """
        team = self.heard_by(robot) if robot is not None else (self.team_all(),)
        claims = self.claims(robot) if robot is not None else self.alive_all() + "/*"
        return (*team, self.state_all(), self.alive_all(), claims)

    def parse_team(self, key: str) -> TeamKey | None:
        """Split a ``team/`` key; None if it does not have the scheme's shape."""
        prefix = self._team_prefix
        if not key.startswith(prefix):
            return None
        parts = key[len(prefix) :].split("/")
        if len(parts) == 3 and parts[1] == "inform":
            return TeamKey(parts[0], "inform", "inform", parts[2])
        if len(parts) == 4:
            return TeamKey(parts[0], parts[1], parts[2], parts[3])
        if len(parts) == 6 and parts[1] == "to":
            return TeamKey(parts[0], parts[3], parts[4], parts[5], parts[2])
        return None

    def robot_of(self, key: str) -> str | None:
        """The robot chunk of an ``alive`` or ``robot`` key."""
        parts = key.split("/")
        if len(parts) >= 4 and parts[2] == "alive":
            return parts[3]
        if len(parts) >= 5 and parts[2] == "robot":
            return parts[3]
        return None
