"""Two user-defined interactions that use each other: a spec binding them must be refused."""

from bite.interactions.base import node
from bite.interactions.sf2 import Assign
from bite.kernel import BehaviorGraph, Interaction

PING = Interaction(
    "PING",
    "allocate",
    BehaviorGraph(
        [node("p", children=("p1", "p2"), points={"allocate": "cyclic_protocols:PONG"}), node("p1"), node("p2")], "p"
    ),
    {"p1": Assign, "p2": Assign},
)
PONG = Interaction(
    "PONG",
    "allocate",
    BehaviorGraph(
        [node("q", children=("q1", "q2"), points={"allocate": "cyclic_protocols:PING"}), node("q1"), node("q2")], "q"
    ),
    {"q1": Assign, "q2": Assign},
)
