"""A forging Zenoh client: a stranger on the router that speaks for robots it is not.

The :class:`Forger` opens its own client session to the team's router (in plain mode nothing stops
it; in lab mode the router's ACL should). It watches the team's traffic to learn which subteams and
decision instances exist, then, on :meth:`Forger.forge`, sends under real robots' keys and with
their ids as sender:

- protocol messages that name things that do not exist (an S1 result for a candidate no behavior
  has, an S2 award of a child that is not there, SF4/SF5/SF9 announcements of a bogus choice);
- S3 ``done`` for every member of every instance seen (premature termination);
- informs with an absurd fact value;
- garbage bytes, a truncated message and an oversized payload;
- liveliness tokens: one for a stranger robot, one for a real robot id (then withdrawn, so the
  team sees that robot "leave" although it never did).

:meth:`Forger.flood` sends many messages for instances that do not exist, from one forged sender.
Every send is counted in :attr:`Forger.sent` by class.
"""

from __future__ import annotations

import asyncio
import threading
from collections.abc import Sequence
from typing import Any

from ..bus import BusConfig
from ..bus.keyexpr import Keys
from ..bus.messages import Codec, Inform, Message
from ..bus.rogue import RogueClient

__all__ = ["BOGUS", "Forger"]

BOGUS = "no_such_behavior"  # what forged results name: a candidate or child no spec has


def _forged_results(sender: str, instance: str, robots: Sequence[str]) -> list[Message]:
    """One forged "result" message per protocol that has one, naming :data:`BOGUS`."""
    from bite.interactions import s1, s2, sf4, sf5, sf9

    out: list[Message] = [
        s1.VoteResult(sender=sender, instance=instance, winner=BOGUS),
        s2.Award(sender=sender, instance=instance, assignment={r: BOGUS for r in robots}),
    ]
    for mod, cls_name in ((sf4, "Decision"), (sf5, "Pick"), (sf9, "Winner"), (sf9, "Commit")):
        cls: Any = getattr(mod, cls_name)
        fields = {f: BOGUS for f in cls.__struct_fields__ if f not in ("sender", "instance", "epoch")}
        try:
            out.append(cls(sender=sender, instance=instance, **fields))
        except TypeError:  # a field that is not a string: skip this one rather than guess
            continue
    return out


class Forger:
    """A hostile client of the router at ``connect`` for ``mission`` (use ``async with``)."""

    def __init__(self, mission: str, connect: tuple[str, ...], robots: Sequence[str], lease_ms: int = 2000) -> None:
        self.keys = Keys(mission)
        self.robots = list(robots)
        self.client = RogueClient(BusConfig(connect=connect, lease_ms=lease_ms))
        self.codec = Codec()
        self.sent: dict[str, int] = {}
        self.seen: dict[tuple[str, str], str] = {}  # (subteam, instance) -> a step tag seen on it
        self.subteams: set[str] = set()
        self._lock = threading.Lock()

    async def __aenter__(self) -> Forger:
        from bite.interactions import BUILTIN, load

        for name in BUILTIN:
            load(name)
        await self.client.__aenter__()
        self.client.watch(self.keys.team_all(), self._on_key)
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.client.__aexit__(*exc)

    def _on_key(self, key: str) -> None:  # zenoh's thread
        parsed = self.keys.parse_team(key)
        if parsed is None:
            return
        with self._lock:
            self.subteams.add(parsed.subteam)
            if parsed.instance != "inform":
                self.seen.setdefault((parsed.subteam, parsed.instance), parsed.step)

    def _put(self, key: str, data: bytes, what: str) -> None:
        if self.client.put(key, data):
            self.sent[what] = self.sent.get(what, 0) + 1

    def _send(self, key: str, msg: Message, what: str) -> None:
        self._put(key, self.codec.encode(msg), what)

    async def forge(self, victim: str) -> None:
        """One round of forgery against what has been seen so far; ``victim``'s token is faked."""
        from bite.interactions.s3 import Done

        with self._lock:
            seen = dict(self.seen)
            subteams = set(self.subteams) or {"team"}
        for (subteam, instance), _step in seen.items():
            for r in self.robots:
                self._send(self.keys.step(subteam, instance, "s3.done", r), Done(sender=r, instance=instance), "done")
            for msg in _forged_results(self.robots[0], instance, self.robots):
                tag = str(type(msg).__struct_config__.tag)
                self._send(self.keys.step(subteam, instance, tag, self.robots[0]), msg, "invalid_result")
        for subteam in subteams:
            r = self.robots[-1]
            key = self.keys.inform(subteam, r)
            self._send(key, Inform(sender=r, facts={"progress": 1e12}), "inform")
            self._put(key, b"\xff\x00garbage", "garbage")
            self._put(key, self.codec.encode(Inform(sender=r, facts={"x": 1.0}))[:-3], "truncated")
            self._put(key, b"\x00" * (1 << 20), "oversized")
        for robot in ("zz-stranger", victim):
            if self.client.token(self.keys.alive(robot)):
                self.sent["token"] = self.sent.get("token", 0) + 1

    def withdraw_tokens(self) -> None:
        """Undeclare every faked token (the team sees those robots leave)."""
        self.client.withdraw_tokens()

    async def flood(self, count: int, subteam: str = "") -> None:
        """``count`` messages for instances that do not exist, yielding to the loop as it goes."""
        from bite.interactions.s3 import Done

        with self._lock:
            team = subteam or next(iter(self.subteams), "team")
        sender = self.robots[0]
        for i in range(count):
            inst = f"flood~decide~{i}"
            self._send(self.keys.step(team, inst, "s3.done", sender), Done(sender=sender, instance=inst), "flood")
            if i % 200 == 0:
                await asyncio.sleep(0)
