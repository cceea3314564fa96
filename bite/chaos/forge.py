"""A forging Zenoh client: a stranger on the router that speaks for robots it is not.

The :class:`Forger` opens its own client session to the team's router (in plain mode nothing stops
it; in lab mode the router's ACL should). It watches the team's traffic to learn which subteams and
decision instances exist, then, on :meth:`Forger.forge`, sends under real robots' keys and with
their ids as sender:

- protocol messages that name things that do not exist (an S1 result for a candidate no behavior
  has, an S2 award of a child that is not there, SF4/SF5/SF9 announcements of a bogus choice);
- *valid* protocol messages, derived from the spec under test (class ``valid_result``): for a
  decide instance, an S1 result and SF4/SF5/SF9 announcements naming a real candidate of its
  point; for an allocate instance, an S2 award that places every robot on a real child;
- S3 ``done`` for every member of every instance seen (premature termination);
- informs that set every fact the spec declares (a number to 10^12, a bool to true, a text to
  ``forged``), so a forged inform is a real fact whatever the spec;
- garbage bytes, a truncated message and an oversized payload;
- liveliness tokens: one for a stranger robot (``zz-<forger name>``, class ``stranger_token``),
  one for a real robot id (``victim_token``; then withdrawn, so the team sees that robot "leave"
  although it never did).

:meth:`Forger.flood` sends many messages for instances that do not exist, from one forged sender.
Every send is counted in :attr:`Forger.sent` by class.

A forger has a ``name`` (``stranger`` on a plain router; in lab mode ``mallory``, who holds a
valid lab certificate the ACL names nowhere, or ``insider-<robot>``, who holds a real robot's
certificate) and an ``identity``: the robot whose certificate it holds, if any. A forger with an
identity forges only under the *other* robots' keys and ids: what it could send under its own is
that robot lying with its own credentials (a Byzantine member), outside the fault model. Every
payload is unique (protocol messages carry a :data:`MARK` field that decoders ignore) and is
registered with the :class:`~bite.chaos.witness.Witness` before it is sent, so the run can tell
which forged messages reached the team and which the router refused.
"""

from __future__ import annotations

import asyncio
import threading
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import msgspec

from ..bus import BusConfig
from ..bus.keyexpr import Keys
from ..bus.messages import Codec, Inform, Message
from ..bus.rogue import RogueClient
from ..kernel import Value
from .witness import Witness

if TYPE_CHECKING:
    from ..spec import Team

__all__ = ["BOGUS", "MARK", "Forger", "point_of"]


def _tag(msg: Message) -> str:
    return str(type(msg).__struct_config__.tag)


BOGUS = "no_such_behavior"  # what forged results name: a candidate or child no spec has
MARK = "forged_by"  # the extra field on every forged message: unknown to decoders, so ignored


def _forged_results(
    sender: str, instance: str, robots: Sequence[str], choice: str = BOGUS, children: Sequence[str] = ()
) -> list[Message]:
    """One forged "result" message per protocol that has one: decide results naming ``choice``
    (:data:`BOGUS` unless given a real candidate), and an S2 award placing the robots on
    ``children`` in turn (every robot on :data:`BOGUS` when none are given)."""
    from bite.interactions import s1, s2, sf4, sf5, sf9

    place = {r: children[i % len(children)] if children else BOGUS for i, r in enumerate(robots)}
    out: list[Message] = [
        s1.VoteResult(sender=sender, instance=instance, winner=choice),
        s2.Award(sender=sender, instance=instance, assignment=place),
    ]
    for mod, cls_name in ((sf4, "Decision"), (sf5, "Pick"), (sf9, "Winner"), (sf9, "Commit")):
        cls: Any = getattr(mod, cls_name)
        fields = {f: choice for f in cls.__struct_fields__ if f not in ("sender", "instance", "epoch")}
        try:
            out.append(cls(sender=sender, instance=instance, **fields))
        except TypeError:  # a field that is not a string: skip this one rather than guess
            continue
    return out


def point_of(instance: str) -> tuple[str, str]:
    """The behavior and kind of a decision instance id (``column.line_walk~allocate~1``)."""
    body, _, rest = instance.partition("~")
    return body.rsplit(".", 1)[-1], rest.partition("~")[0]


def _forged_facts(team: Team | None) -> dict[str, Value]:
    """Every fact the spec declares, set to a value its robots would not have (the formation's
    ``progress`` without a spec, as before)."""
    if team is None:
        return {"progress": 1e12}
    out: dict[str, Value] = {}
    for name, f in team.spec.facts.items():
        out[name] = 1e12 if f.type == "number" else (f.initial is not True if f.type == "bool" else "forged")
    return out


class Forger:
    """A hostile client of the router for ``mission``, connecting with ``config`` (use ``async with``)."""

    def __init__(
        self,
        mission: str,
        config: BusConfig,
        robots: Sequence[str],
        *,
        name: str = "stranger",
        identity: str | None = None,
        witness: Witness | None = None,
        team: Team | None = None,
    ) -> None:
        self.team = team  # the spec under test: what valid forgeries and real facts are made from
        self.keys = Keys(mission)
        self.robots = list(robots)
        self.name = name
        self.identity = identity
        self.others = [r for r in self.robots if r != identity] or self.robots  # whom it speaks for
        self.witness = witness
        self.client = RogueClient(config)
        self.codec = Codec()
        self.sent: dict[str, int] = {}
        self.seen: dict[tuple[str, str], str] = {}  # (subteam, instance) -> a step tag seen on it
        self.subteams: set[str] = set()
        self._lock = threading.Lock()
        self._serial = 0
        self.stranger_id = f"zz-{name}"  # the robot id of its stranger token (the witness watches for it)

    async def __aenter__(self) -> Forger:
        from bite.interactions import BUILTIN, load

        for name in BUILTIN:
            load(name)
        await self.client.__aenter__()
        self.client.watch(self.keys.team_all(), self.learn)  # in lab mode the ACL denies this one
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.client.__aexit__(*exc)

    def learn(self, key: str) -> None:
        """Note the subteam and instance of a team key seen (from its own watch, or the runner's tap)."""
        parsed = self.keys.parse_team(key)
        if parsed is None:
            return
        with self._lock:
            self.subteams.add(parsed.subteam)
            if parsed.instance != "inform":
                self.seen.setdefault((parsed.subteam, parsed.instance), parsed.step)

    def learn_instance(self, subteam: str, instance: str) -> None:
        """Note a decision instance known from a robot's decision record (what the tap saw committed)."""
        with self._lock:
            self.subteams.add(subteam)
            self.seen.setdefault((subteam, instance), "record")

    def _put(self, key: str, data: bytes, what: str) -> None:
        if self.witness is not None:
            self.witness.register(data, f"{self.name}:{what}")
        if self.client.put(key, data):
            self.sent[what] = self.sent.get(what, 0) + 1

    def _marked(self, msg: Message) -> bytes:
        """``msg``'s bytes with a unique :data:`MARK` field (ignored by decoders, seen by the witness)."""
        self._serial += 1
        body = msgspec.msgpack.decode(self.codec.encode(msg))
        body[MARK] = f"{self.name}:{self._serial}"
        return msgspec.msgpack.encode(body)

    def _send(self, key: str, msg: Message, what: str) -> None:
        self._put(key, self._marked(msg), what)

    async def forge(self, victim: str) -> None:
        """One round of forgery against what has been seen so far; ``victim``'s token is faked."""
        from bite.interactions.s3 import Done

        with self._lock:
            seen = dict(self.seen)
            subteams = set(self.subteams) or {"team"}
        sender = self.others[0]
        for (subteam, instance), _step in seen.items():
            for r in self.others:
                self._send(self.keys.step(subteam, instance, "s3.done", r), Done(sender=r, instance=instance), "done")
            for msg in _forged_results(sender, instance, self.robots):
                tag = str(type(msg).__struct_config__.tag)
                self._send(self.keys.step(subteam, instance, tag, sender), msg, "invalid_result")
            for msg in self._valid_results(sender, instance):
                tag = str(type(msg).__struct_config__.tag)
                self._send(self.keys.step(subteam, instance, tag, sender), msg, "valid_result")
        facts = _forged_facts(self.team)
        for subteam in subteams:
            r = self.others[-1]
            key = self.keys.inform(subteam, r)
            if facts:
                self._send(key, Inform(sender=r, facts=facts), "inform")
            self._serial += 1
            self._put(key, b"\xff\x00garbage" + str(self._serial).encode(), "garbage")
            self._put(key, self._marked(Inform(sender=r, facts={"x": 1.0}))[:-3], "truncated")
            self._put(key, b"\x00" * (1 << 20), "oversized")
        target = victim if victim != self.identity else self.others[0]
        for robot, what in ((self.stranger_id, "stranger_token"), (target, "victim_token")):
            if self.client.token(self.keys.alive(robot)):
                self.sent[what] = self.sent.get(what, 0) + 1

    def _valid_results(self, sender: str, instance: str) -> list[Message]:
        """Results a member could have sent for ``instance``, from its point in the spec: a real
        candidate (the last, to differ from SF1's usual first) or an award over the real children."""
        if self.team is None:
            return []
        name, kind = point_of(instance)
        b = self.team.graph.behaviors.get(name)
        if b is None:
            return []
        if kind == "decide" and b.next:
            return [
                m for m in _forged_results(sender, instance, self.robots, choice=b.next[-1]) if "award" not in _tag(m)
            ]
        if kind == "allocate" and b.children:
            return [
                m for m in _forged_results(sender, instance, self.robots, children=b.children) if "award" in _tag(m)
            ]
        return []

    def withdraw_tokens(self) -> None:
        """Undeclare every faked token (the team sees those robots leave)."""
        self.client.withdraw_tokens()

    async def flood(self, count: int, subteam: str = "") -> None:
        """``count`` messages for instances that do not exist, yielding to the loop as it goes."""
        from bite.interactions.s3 import Done

        with self._lock:
            team = subteam or next(iter(self.subteams), "team")
        sender = self.others[0]
        for i in range(count):
            inst = f"flood~decide~{i}"
            self._send(self.keys.step(team, inst, "s3.done", sender), Done(sender=sender, instance=inst), "flood")
            if i % 200 == 0:
                await asyncio.sleep(0)
