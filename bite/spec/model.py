"""The team spec as typed, frozen structures (decoded from YAML with msgspec).

A spec holds the mission's robots, its subteams, the facts its conditions read, the behavior
graph with the interaction bound at each point, and named configurations that rebind labelled
points. ``bite schema`` prints the JSON Schema of :class:`TeamSpec`.
"""

from __future__ import annotations

from typing import Annotated, Literal

import msgspec

__all__ = [
    "BehaviorSpec",
    "Binding",
    "Configuration",
    "FactSpec",
    "InterruptSpec",
    "RobotSpec",
    "Settings",
    "TeamSpec",
]

Name = Annotated[str, msgspec.Meta(pattern=r"^[A-Za-z][A-Za-z0-9_-]*$", description="a name: letters, digits, _ and -")]
Scalar = float | int | bool | str


class _Strict(msgspec.Struct, frozen=True, forbid_unknown_fields=True, omit_defaults=True):
    pass


class RobotSpec(_Strict, frozen=True):
    """One robot of the team."""

    id: Name
    color: str | None = None
    start: (
        Annotated[list[float], msgspec.Meta(min_length=3, max_length=3, description="x mm, y mm, heading degrees")]
        | None
    ) = None
    attributes: dict[str, Scalar] = {}
    driver: (
        Annotated[
            Name | dict[str, Scalar],
            msgspec.Meta(description="this robot's driver: a name (player), or {kind: player, ...options}"),
        ]
        | None
    ) = None  # None: the run's default driver (bite run --driver, bite-agent --driver)


class FactSpec(_Strict, frozen=True):
    """A world-model fact that conditions may read."""

    type: Literal["number", "bool", "text"] = "number"
    initial: Scalar | None = None
    merge: Annotated[
        Literal["latest", "max", "min", "local"],
        msgspec.Meta(description="how a teammate's report combines with what this robot knows"),
    ] = "latest"
    report: Annotated[bool, msgspec.Meta(description="summarise this number (mean, worst) at the end of a run")] = False
    doc: str = ""


class Binding(_Strict, frozen=True):
    """The interaction used at a point, with the point's label (configurations rebind by label)."""

    use: str
    label: Name | None = None


Point = Annotated[
    Binding | str, msgspec.Meta(description="an interaction name (SF1, SF8, module:NAME) or {use, label}")
]


class InterruptSpec(_Strict, frozen=True):
    """An emergency on a team behavior: the member whose own facts make ``when`` true leaves the
    behavior at once, alarms its subteam, and the subteam runs ``do``; then ``resume``."""

    when: Annotated[str, msgspec.Meta(description="the emergency, e.g. 'obstacle > 0'")]
    do: Annotated[str, msgspec.Meta(description="the team behavior the same subteam runs instead")]
    resume: Annotated[
        Literal["next", "restart", "abort"],
        msgspec.Meta(description="after do: the interrupted behavior's successors, it again, or fail"),
    ] = "next"


class BehaviorSpec(_Strict, frozen=True):
    """One behavior of the graph."""

    team: bool = False
    doc: str = ""
    when: Annotated[str, msgspec.Meta(description="precondition, e.g. 'peers_seen >= 2'")] | None = None
    until: Annotated[str, msgspec.Meta(description="termination condition")] | None = None
    next: list[str] = []
    children: list[str] = []
    taskwork: Annotated[str, msgspec.Meta(description="module:Class of an atomic behavior")] | None = None
    params: dict[str, Scalar] = {}
    members: Annotated[int, msgspec.Meta(ge=1)] | None = None
    subteam: (
        Annotated[Name, msgspec.Meta(description="a declared subteam that runs this child: no allocation for it")]
        | None
    ) = None
    decide: Point | None = None
    allocate: Point | None = None
    terminate: Point | None = None
    interrupts: list[InterruptSpec] = []


class Configuration(_Strict, frozen=True):
    """A named rebinding of labelled points (paper, Table II)."""

    points: dict[str, str]
    doc: str = ""


class Settings(_Strict, frozen=True):
    """Run-time settings of the mission."""

    timeouts: Annotated[dict[str, float], msgspec.Meta(description="interaction name -> seconds")] = {}
    join_timeout: float = 30.0
    mission_timeout: float = 600.0
    on_member_lost: Literal["abort", "continue", "reallocate"] = "reallocate"
    on_split: Literal["fail", "warn"] = "fail"  # members committed different results for one instance
    router_outage: float = 10.0  # seconds to wait for the team when this robot loses every teammate at once
    stall_timeout: float = 10.0  # seconds a team may stand still waiting on a lost robot's part; 0: forever
    alarm_ack_timeout: Annotated[
        float, msgspec.Meta(gt=0, description="seconds an interrupt's detector waits for every member's ack")
    ] = 0.5


class TeamSpec(_Strict, frozen=True):
    """A team task: robots, organization, facts, behavior graph, configurations."""

    mission: Name
    robots: list[RobotSpec]
    start: str
    behaviors: dict[str, BehaviorSpec]
    subteams: dict[str, list[str]] = {}
    facts: dict[str, FactSpec] = {}
    configurations: dict[str, Configuration] = {}
    default_configuration: str | None = None
    settings: Settings = Settings()
    doc: str = ""
