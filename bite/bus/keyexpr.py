"""The key-expression scheme, in one place.

::

    bite/<mission>/alive/<robot>                                liveliness token per agent
    bite/<mission>/alive/<robot>/<kind>/<value>                 a mark: a token that says one thing about
                                                                its robot to the whole team (``spec``: the
                                                                spec digest it runs; ``end``: how it ended)
    bite/<mission>/team/<subteam>/<instance>/<step>/<robot>     traffic of one decision instance
                                                                (and an interrupt's alarm and acks:
                                                                <instance> <path>~interrupt, <step>
                                                                alarm or ack)
    bite/<mission>/team/<subteam>/to/<to>/<instance>/<step>/<robot>
                                                                the same, meant for member <to> only
    bite/<mission>/team/<subteam>/inform/<robot>                world-model facts for a subteam
    bite/<mission>/robot/<robot>/state/<subteam>                stack and status, for monitors and the
                                                                members of the subteam it works in now
    bite/<mission>/robot/<robot>/state                          the same while it joins, and its heartbeats:
                                                                monitors only
    bite/<mission>/robot/<robot>/decision                       what the robot committed, per instance (for
                                                                monitors)
    bite/<mission>/robot/<robot>/commits/<to>                   what it committed lately, for member <to> of
                                                                those instances (the next after it, in a
                                                                ring of their members) to compare

A robot only publishes under keys whose robot chunk is its own id, so a router ACL can keep robot
``a`` from speaking for robot ``b``; receivers also drop messages whose sender field disagrees with
the key. A message meant for one member (a ballot to its caller, a bid to the auctioneer, an
acknowledgement) goes to that member's *inbox* under the point's subteam: only ``<to>`` subscribes
to it (and the lab ACL forwards it to ``<to>`` alone), so the other members never receive or decode
it. Scoping is delivery: a robot subscribes to the subteams it belongs to now (:meth:`Keys.scope`)
and its own inbox (:meth:`Keys.inbox_of`), so a subteam's traffic reaches its members only, and a
router forwards across a link only what someone behind it subscribed to. Each key shape is
written once, as a template below: the keys the bus uses and the key expressions a lab ACL
allows (:meth:`Keys.published_by`, :meth:`Keys.subscriptions`) are both made from them, so
changing the scheme cannot silently break a deployment's ACL. Chunks are made
canonical: characters zenoh reserves (``* $ ? #``) and ``/`` inside a chunk are replaced, so every
key built here is valid.
"""

from __future__ import annotations

import functools
import re
from dataclasses import dataclass

__all__ = ["TEAM", "Keys", "TeamKey", "chunk"]

TEAM = "team"  # the whole team's subteam: every robot's scope, always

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
_STATE = "{root}/robot/{robot}/state/{subteam}"
_LOBBY = "{root}/robot/{robot}/state"  # a joining robot's state, a heartbeat: for no subteam, monitors only
_MARK = "{root}/alive/{robot}/{kind}/{value}"
_DECISION = "{root}/robot/{robot}/decision"
_COMMITS = "{root}/robot/{robot}/commits/{to}"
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

    def mark(self, robot: str, kind: str, value: str) -> str:
        """A mark of ``robot``: a liveliness token whose key says one thing about it to the team."""
        return _MARK.format(root=self.root, robot=chunk(robot), kind=chunk(kind), value=chunk(value))

    def marks_all(self) -> str:
        """Every robot's marks."""
        return _MARK.format(root=self.root, robot="*", kind="*", value="*")

    def parse_mark(self, key: str) -> tuple[str, str, str] | None:
        """``(robot, kind, value)`` of a mark's key; None if it has another shape."""
        parts = key.split("/")
        if len(parts) != 6 or parts[2] != "alive":
            return None
        return parts[3], parts[4], parts[5]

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
        """Every key expression ``robot``'s bus may subscribe to: what is sent to any subteam (it
        subscribes only to its own subteams', :meth:`scope`), and its own inbox."""
        return (
            _STEP.format(root=self.root, subteam="*", instance="*", step="*", robot="*"),
            _INFORM.format(root=self.root, subteam="*", robot="*"),
            self.inbox_of(robot),
        )

    def scope(self, subteam: str) -> tuple[str, str]:
        """What a member of ``subteam`` subscribes to while it belongs to it: the messages sent to
        all of it, and the facts told to it."""
        s = chunk(subteam)
        return (
            _STEP.format(root=self.root, subteam=s, instance="*", step="*", robot="*"),
            _INFORM.format(root=self.root, subteam=s, robot="*"),
        )

    def scope_all(self, subteam: str) -> str:
        """Every team key of ``subteam`` (what a new member asks its teammates for)."""
        return f"{self._team_prefix}{chunk(subteam)}/**"

    def inbox_of(self, robot: str) -> str:
        """What is meant for ``robot`` alone, in any subteam."""
        return _INBOX.format(root=self.root, subteam="*", to=chunk(robot), instance="*", step="*", robot="*")

    def state(self, robot: str, subteam: str | None = TEAM) -> str:
        """The state of ``robot``, for monitors and the members of ``subteam`` (where it works now);
        ``None``: for monitors only (a robot that has not joined a subteam yet)."""
        if subteam is None:
            return _LOBBY.format(root=self.root, robot=chunk(robot))
        return _STATE.format(root=self.root, robot=chunk(robot), subteam=chunk(subteam))

    def states_of(self, subteam: str) -> str:
        """Every robot's state published for the members of ``subteam``."""
        return _STATE.format(root=self.root, robot="*", subteam=chunk(subteam))

    def decision(self, robot: str) -> str:
        """The decision records of ``robot`` (one message per committed instance, for monitors)."""
        return _DECISION.format(root=self.root, robot=chunk(robot))

    def decision_all(self) -> str:
        """Every robot's decision records."""
        return _DECISION.format(root=self.root, robot="*")

    def commits(self, robot: str, to: str) -> str:
        """What ``robot`` committed lately, for ``to`` to compare with its own commits."""
        return _COMMITS.format(root=self.root, robot=chunk(robot), to=chunk(to))

    def commits_for(self, robot: str) -> str:
        """Every robot's commits meant for ``robot``."""
        return _COMMITS.format(root=self.root, robot="*", to=chunk(robot))

    def state_all(self) -> str:
        """Every robot's state, whatever subteam it was published for (what a monitor hears)."""
        return _STATE.format(root=self.root, robot="*", subteam="**")

    def published_by(self, robot: str) -> tuple[str, ...]:
        """Key expressions covering every key ``robot`` publishes data under (for an ACL)."""
        r = chunk(robot)
        return (
            _STEP.format(root=self.root, subteam="*", instance="*", step="*", robot=r),
            _INBOX.format(root=self.root, subteam="*", to="*", instance="*", step="*", robot=r),
            _INFORM.format(root=self.root, subteam="*", robot=r),
            _STATE.format(root=self.root, robot=r, subteam="*"),
            _DECISION.format(root=self.root, robot=r),
            _LOBBY.format(root=self.root, robot=r),
            _COMMITS.format(root=self.root, robot=r, to="*"),
        )

    def tokens_of(self, robot: str) -> tuple[str, ...]:
        """Key expressions covering every liveliness token ``robot`` declares (for an ACL): its
        membership token, its claims (:mod:`bite.bus.claim`) and its marks."""
        r = chunk(robot)
        return (self.alive(robot), self.claims(robot), _MARK.format(root=self.root, robot=r, kind="*", value="*"))

    def subscriptions(self, robot: str | None = None) -> tuple[str, ...]:
        """What an agent may subscribe to: its subteams' traffic, their robots' states, liveliness.

        With ``robot``, what that robot's bus may declare (traffic sent to all of any subteam, of
        which it declares its own subteams', and its own inbox: :meth:`heard_by`); without, what a
        monitor declares (all team traffic).
        """
        team = self.heard_by(robot) if robot is not None else (self.team_all(),)
        claims = self.claims(robot) if robot is not None else self.alive_all() + "/*"
        heard = (self.commits_for(robot),) if robot is not None else ()
        return (*team, self.state_all(), *heard, self.alive_all(), claims, self.marks_all())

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
