"""One agent's connection to the team: channels for decisions, informs, state, membership.

:class:`Bus` is the member side of the bus (:mod:`bite.bus.port`): one robot's dispatch by
decision instance, its pending messages, rounds, resend log and channels, on a carrier that is
its own session (:class:`~bite.bus.own.OwnSession`) or the process's shared one
(:class:`~bite.bus.hub.Hub`, with ``BusConfig(share_session=True)``). What it tells its owner
goes through the :class:`~bite.bus.port.BusEvents` it is made with.

**Subscriptions follow membership.** The bus subscribes to the subteams this robot belongs to
now (:meth:`Bus.scope`: along its stack, from the team down to its current subteam, plus the
subteam of any channel open) and to its own inbox, and drops a subteam's subscriptions when the
robot leaves it; what a subteam is told reaches its members only. A robot that joins a subteam
asks its teammates there for what they sent before its subscription took (:mod:`bite.bus.replay`).
Robot states go the same way: a robot's state is published for the subteam it works in now (the
innermost on its stack with other members; for monitors only while it joins), and the state that
tells a returning robot it was dropped for the whole team. What the whole team must know of
every robot rides on liveliness instead, as *marks* (:meth:`Bus.mark`: tokens whose key says it):
which spec it runs, and how it ended (a teammate whose token vanishes counts as lost unless it
said it was done). Monitors and taps hear every state.

Dispatch is in-process by decision instance, so a message that arrives before this robot reaches
the point is kept until the instance opens (bounded per sender, :class:`~bite.bus.pending.Pending`).
Messages of closed instances are ignored. What this robot sent lately is kept and sent again to a
teammate whose liveliness token comes back after vanishing (an outage or a cut link), and copies
already received are dropped (:mod:`bite.bus.resend`). Losing the router is told apart from losing
teammates: when tokens vanish while this client has no router, the bus is *cut off* (``cut_off``,
``BusEvents.cut_off``) and keeps the membership it had, so decisions made meanwhile see the team
they would have seen; once it reconnects, a liveliness query says who really left. A message
that is too large, malformed, or whose sender disagrees with its key is counted, logged and
dropped; it never ends a subscription.

Lifecycle: ``await bus.start()`` opens the session (in a thread), declares the subscribers and the
liveliness token; ``await bus.close()`` undeclares everything and closes the session. Use it as
``async with Bus(...) as bus``.
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import time
from collections.abc import Iterable
from functools import partial
from typing import Any

import msgspec
import structlog

from ..errors import ClosedError, DuplicateRobotError, RouterUnreachable, WireError
from ..kernel.interaction import MembersChanged
from .bridge import Received, Relay, direct
from .channel import BusChannel, message_tag
from .claim import Claim
from .hub import Run, shares
from .hub import join as join_hub
from .keyexpr import TEAM, Keys, TeamKey, chunk
from .liveliness import ALIVE_PENDING, Liveliness
from .membership import Membership
from .messages import AlarmMessage, Codec, Commits, DecisionRecord, Inform, Message, RobotState
from .own import OwnSession
from .pending import Pending
from .port import BusCounters, BusEvents, Carrier
from .replay import REPLAY_S
from .resend import RESENT, InformOrder, SentLog, seq_bytes, seq_of
from .rounds import Rounds
from .session import BusConfig, open_session

__all__ = ["Bus", "BusCounters", "BusEvents"]

_log = structlog.get_logger("bite.bus")

FINAL = ("done", "failed", "stopped")  # the statuses a robot's last state may have


class Bus:
    """Zenoh traffic of one robot in one mission (the member side: :class:`~bite.bus.port.Member`)."""

    def __init__(
        self,
        mission: str,
        robot: str,
        config: BusConfig,
        *,
        events: BusEvents | None = None,
        pending_limit: int = 4096,
        pending_per_sender: int = 512,
        channel_capacity: int = 1024,
        codec: Codec | None = None,
        resend_keep_s: float = 60.0,
    ) -> None:
        self.mission = mission
        self.robot = robot
        self.me = chunk(robot)  # this robot's key chunk (its inbox, its own messages' keys)
        self.config = config
        self.events = events or BusEvents()
        self.keys = Keys(mission)
        self._team_head = self.keys.team_all()[:-2]  # bite/<mission>/team/ (a hub's keys say the same)
        self.codec = codec or Codec()
        self.counters = BusCounters()
        self.membership = Membership()
        self.duplicate_of: str | None = None
        self._claim: Claim | None = None
        self._capacity = channel_capacity
        self._channels: dict[str, BusChannel] = {}
        self._pending = Pending(pending_limit, pending_per_sender, known=self.membership.has)
        self.sent_log = SentLog(resend_keep_s, group_of=self._replay_group)
        self._inform_order = InformOrder()
        self._inform_seq = time.time_ns()  # increasing across restarts of this robot's agent
        self.liveliness = Liveliness(self)  # tokens lost and back, this client cut off (bite.bus.liveliness)
        self.rounds = Rounds()  # collected on zenoh's side, handed to the loop whole
        self._closed_ids: collections.OrderedDict[str, None] = collections.OrderedDict()
        self._carrier: Carrier | None = None
        self._entities: list[Any] = []
        self._stack: tuple[str, ...] = ()  # the subteams of this robot's stack, as last told (scope)
        self._stack_chunks = frozenset((TEAM,))  # their key chunks, and the team's
        self._scopes: frozenset[str] = frozenset()  # the subteams subscribed to now
        self._home: str | None = None  # the subteam this robot's state is published for (None: monitors only)
        self._marks: dict[tuple[str, str], Any] = {}  # (kind, value) -> this robot's mark token
        self._state_keys: dict[str | None, str] = {}  # subteam -> this robot's state key for it
        # which states it hears: none (""), "every" (a monitor), "scoped" (those published for its subteams)
        self._states = ""
        self._decision_key = ""  # made at the first decision (the keys change when the bus joins a hub)
        self._commits_keys: dict[str, str] = {}  # recipient -> key of this robot's commits for it
        self._token: Any = None
        self._started = False

    async def __aenter__(self) -> Bus:
        await self.start()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    async def start(
        self,
        *,
        states: bool = False,
        monitor_states: bool = False,
        token: bool = True,
        connect_within: float = 30.0,
    ) -> None:
        """Open the session, subscribe, and declare this robot alive.

        ``states``: hear the states robots publish for this robot's subteams
        (:attr:`BusEvents.state`), and every robot's marks (:attr:`BusEvents.mark`);
        ``monitor_states``: every robot's states, as a monitor. A router that
        is not up yet (nothing answers) is retried with backoff for ``connect_within`` seconds (an
        agent may start before its router); then RouterUnreachable names the endpoints tried. A
        router that answers but refuses, or a bad setup, fails at once.
        """
        loop = asyncio.get_running_loop()
        deadline = loop.time() + connect_within
        backoff = 0.2
        while True:
            try:
                self._carrier = await self._open(loop)
                break
            except RouterUnreachable as exc:  # nothing answers yet; a refusal or a bad setup is not retried
                if self.config.mode != "client" or loop.time() + backoff > deadline:
                    raise
                log = _log.warning if backoff == 0.2 else _log.debug  # say it once, not at every retry
                log("router_unreachable_retrying", error=str(exc), retry_for_s=connect_within)
                await asyncio.sleep(backoff)
                backoff = min(2.0, backoff * 2)
        carrier = self._carrier
        s = carrier.session
        try:
            carrier.attach(self)  # this robot's inbox: ballots meant for another member never come here
        except DuplicateRobotError:
            await self.close()
            raise
        self._apply_scope()
        self.liveliness.bind(s, token=token)
        # zenoh says when this client's transport to its router closes, even if it reconnects at once
        self._entities.append(s.info.declare_transport_events_listener(partial(self.liveliness.transport_thread, loop)))
        # liveliness through a relay on zenoh's thread: no reader thread waits (and wakes) for it
        live = self.liveliness
        relay = Relay(loop, live.on_alive, max_pending=ALIVE_PENDING, on_drop=partial(live.dropped_thread, loop))
        self._entities.append(s.liveliness().declare_subscriber(self.keys.alive_all(), direct(relay), history=True))
        if states or monitor_states:
            self._states = "every" if monitor_states else "scoped"
            carrier.watch_states(self, every=monitor_states)
        if states:  # marks, as tokens: a teammate's that were declared before this bus started too
            # both on zenoh's thread (they only hand over to the loop): no Python thread of their own
            marks = direct(Relay(loop, self.on_marks, max_pending=ALIVE_PENDING))
            self._entities.append(s.liveliness().declare_subscriber(self.keys.marks_all(), marks, history=True))
            commits = direct(Relay(loop, self.on_commits))  # teammates' commits meant for this robot to compare
            self._entities.append(s.declare_subscriber(self.keys.commits_for(self.robot), commits))
        if token:
            key = self.keys.alive(self.robot)
            if await asyncio.to_thread(self._present, key):
                await self.close()
                raise DuplicateRobotError(
                    f"robot {self.robot!r} is already running in mission {self.mission!r}: "
                    "another agent holds its liveliness token (give this one another --robot)"
                )
            self._token = s.liveliness().declare_token(key)
            self._claim = Claim(s, self.keys, self.robot, loop, self._duplicate)
        self._started = True

    async def _open(self, loop: asyncio.AbstractEventLoop) -> Carrier:
        """A session of this bus's own, or the process's shared one (:func:`~bite.bus.hub.shares`)."""
        if not shares(self.config):
            return OwnSession(loop, await asyncio.to_thread(open_session, self.config))
        hub = await join_hub(self.mission, self.config)
        self.keys = hub.keys  # parsed once for every bus of the hub
        if type(self.codec) is Codec:  # decoded once too (a codec of another kind stays this bus's own)
            self.codec = hub.codec(self.codec.max_bytes)
        return hub

    def _duplicate(self, earlier: str) -> None:
        self.duplicate_of = earlier
        _log.error("duplicate_robot", robot=self.robot, earlier_claim=earlier)
        self.events.duplicate(earlier)

    @property
    def session(self) -> Any:
        """The open zenoh session (for tools that measure the transport beside the bus)."""
        if self._carrier is None:
            raise ClosedError("the bus is closed")
        return self._carrier.session

    @property
    def carrier(self) -> Carrier | None:
        """The session side this bus is on while open: its own session or the process's hub."""
        return self._carrier

    @property
    def cut_off(self) -> bool:
        """True while this client has lost its router: membership is held as it was
        (:mod:`bite.bus.liveliness`)."""
        return self.liveliness.cut_off

    @property
    def scopes(self) -> frozenset[str]:
        """The subteams (key chunks) this bus subscribes to now."""
        return self._scopes

    def _present(self, key: str) -> bool:
        """True when some session already holds liveliness token ``key`` (blocking, bounded)."""
        replies = self.session.liveliness().get(key, timeout=1.0)
        return any(r.ok is not None for r in replies)

    async def close(self) -> None:
        """Undeclare everything and close the session (idempotent, bounded)."""
        carrier, self._carrier = self._carrier, None
        if carrier is None:
            return
        if self._claim is not None:
            self._claim.close()
        self.liveliness.close()
        marks, self._marks = list(self._marks.values()), {}
        for ch in list(self._channels.values()):
            ch.closed = True
        try:
            for m in marks:
                m.undeclare()
            if self._token is not None:
                self._token.undeclare()
            for e in self._entities:
                e.undeclare()
        except Exception as exc:  # a zenoh error: the session is going anyway
            _log.warning("undeclare_failed", error=str(exc))
        await carrier.release(self)  # the last member of a hub out closes the shared session

    # -- membership of subteams -----------------------------------------------------------------

    def scope(self, subteams: Iterable[str]) -> None:
        """This robot belongs to ``subteams`` now (its stack's, outermost first): subscribe to
        them (and the team, and the subteam of any open channel), drop the rest; its state is
        published for the innermost of them unless told otherwise (:meth:`publish_state`). Cheap
        when nothing changed."""
        stack = tuple(subteams)
        if stack == self._stack:
            return
        self._stack, self._home = stack, chunk(stack[-1] if stack else TEAM)
        self._stack_chunks = frozenset(chunk(s) for s in (TEAM, *stack))
        self._apply_scope()

    def mark(self, kind: str, value: str) -> None:
        """Tell the whole team one thing about this robot, as a liveliness token (``kind``/``value``
        key chunks; :attr:`BusEvents.mark` on every teammate, one that starts later too). It stays
        until the bus closes; another of the same kind is added beside it."""
        if self._carrier is None:
            raise ClosedError("the bus is closed")
        if (kind, value) not in self._marks:
            self._marks[kind, value] = self._carrier.session.liveliness().declare_token(
                self.keys.mark(self.robot, kind, value)
            )

    def _apply_scope(self) -> None:
        if self._carrier is None:
            return
        want = self._stack_chunks.union(chunk(ch.subteam) for ch in self._channels.values())
        # the subteam named after this robot is it alone (no subteam may take a robot's name): no
        # one else sends there, its own messages come back without zenoh, and no one is there to ask
        want = want - {self.me}
        if want == self._scopes:
            return
        self._scopes = want
        added = self._carrier.scope(self, sorted(want))
        self.counters.scopes += len(added)

    # -- sending ------------------------------------------------------------------------------

    def publish(
        self,
        key: str,
        message: Message,
        *,
        priority: str = "high",
        monitoring: bool = False,
        remote: bool = False,
        keep: bool = True,
        attachment: bytes | None = None,
        fixed: bool = False,
        unheard: bool = False,
        tag: str = "",
        express: bool = False,
    ) -> None:
        """Encode and put ``message`` under ``key`` (from the loop thread; never blocks long);
        ``remote``: not to this session's own subscribers (the caller delivers its own copy);
        ``keep``: remember it, to send again to a teammate that was out of reach; ``fixed``: a
        key this robot uses again and again, ``unheard``: one whose puts no one may hear (both:
        see :mod:`bite.bus.publishers`); ``tag``: the message's, when the caller has it at hand;
        ``express``: sent at once, not batched with what follows (an interrupt's alarm)."""
        if self._carrier is None:
            raise ClosedError("the bus is closed")
        data = self.codec.encode(message)
        high = priority == "high"
        self._carrier.put(
            self,
            key,
            data,
            high=high,
            remote=remote,
            attachment=attachment,
            fixed=fixed,
            unheard=unheard,
            express=express,
        )
        if keep:
            self.sent_log.add(key, data, high=high, attachment=attachment)
        if monitoring:
            self.counters.state_sent += 1
            self.counters.state_bytes += len(data)
        else:
            self.counters.sent += 1
            self.counters.sent_bytes += len(data)
            tag = tag or message_tag(type(message))[0]
            self.counters.by_tag[tag] = self.counters.by_tag.get(tag, 0) + 1

    def inform(self, subteam: str, message: Inform, *, priority: str = "high") -> None:
        """Send facts to ``subteam`` (Algorithm 2 uses high priority, helpful ones low), numbered so
        that a copy sent again after an outage never overrides a newer value."""
        self._inform_seq += 1
        key = self.keys.inform(subteam, self.robot)
        # not to this session: an inform heard under this robot's own key is then someone else's
        self.publish(key, message, priority=priority, remote=True, attachment=seq_bytes(self._inform_seq), fixed=True)

    def publish_state(
        self, state: RobotState, *, subteam: str | None = "", final: bool = False, wide: bool = False
    ) -> None:
        """Publish this robot's state for monitors and the members of ``subteam`` (by default the
        innermost of :meth:`scope`'s; ``None``, or no scope yet: for monitors only, as while it
        joins, since the team learns a joining robot's spec from its mark): low priority and
        droppable. One ``wide`` (a returning robot must learn it was dropped) goes to the whole
        team; a final one (done, failed, stopped) reliably at high priority (and sent again to a
        teammate that was out of reach); the team learns that the robot ended from its ``end``
        mark. Not to this session's own state subscriber: nothing here reads its own state, and
        hearing it back woke an idle agent once a second for nothing."""
        where: str | None
        if wide:
            where = TEAM
        elif subteam == "":
            where = self._home
        else:
            where = None if subteam is None else chunk(subteam)
        key = self._state_keys.get(where)
        if key is None:
            key = self._state_keys[where] = self.keys.state(self.robot, where)
        self.publish(
            key,
            state,
            priority="high" if final else "low",
            monitoring=True,
            keep=final,
            fixed=True,
            remote=True,
        )

    def resend(self, since: float) -> int:
        """Put again what this robot sent since monotonic time ``since``; how many."""
        if self._carrier is None:
            return 0
        again = self.sent_log.since(since)
        for s in again:
            seq, _ = seq_of(s.attachment)
            mark = RESENT if seq is None else seq_bytes(seq, resent=True)
            self._carrier.put(
                self,
                s.key,
                s.data,
                high=s.high,
                remote=True,
                attachment=mark,
                fixed=False,
                unheard=False,
                express=False,
            )
        self.counters.resent += len(again)
        return len(again)

    def _replay_group(self, key: str) -> str:
        """The subteam part of a team key (``bite/<mission>/team/<subteam>/``), what a new member of
        that subteam asks for; "" for any other key."""
        head = self._team_head
        if not key.startswith(head):
            return ""
        end = key.find("/", len(head))
        return key[: end + 1] if end > 0 else ""

    def replay(self, key: str) -> list[tuple[str, bytes, bytes | None]]:
        """What this robot sent to the subteam of key expression ``key`` (``team/<subteam>/**``) in
        the last ``REPLAY_S`` seconds, not to one member's inbox, marked as copies sent again."""
        prefix = key[:-2] if key.endswith("/**") else key
        out: list[tuple[str, bytes, bytes | None]] = []
        for s in self.sent_log.since(time.monotonic() - REPLAY_S, group=prefix):
            if not s.key.startswith(prefix) or "/to/" in s.key[len(prefix) :]:
                continue
            seq, _ = seq_of(s.attachment)
            out.append((s.key, s.data, RESENT if seq is None else seq_bytes(seq, resent=True)))
        return out

    def publish_decision(self, record: DecisionRecord) -> None:
        """Publish what this robot committed for one decision instance, reliably, for monitors
        (not put while none listens)."""
        key = self._decision_key
        if not key:
            key = self._decision_key = self.keys.decision(self.robot)
        self.publish(key, record, priority="high", monitoring=True, fixed=True, unheard=True)

    def publish_commits(self, to: str, commits: dict[str, str]) -> None:
        """Send member ``to`` what this robot committed lately (instance -> result), reliably: it
        compares them with its own (:attr:`BusEvents.commits`)."""
        key = self._commits_keys.get(to)
        if key is None:
            key = self._commits_keys[to] = self.keys.commits(self.robot, to)
        self.publish(key, Commits(sender=self.robot, commits=commits), monitoring=True, keep=False, fixed=True)

    # -- channels (the kernel's ChannelFactory) -------------------------------------------------

    def open(self, subteam: str, instance: str) -> BusChannel:
        """A channel for ``instance``; messages that arrived early are delivered first."""
        ch = BusChannel(self, subteam, instance, self._capacity)
        self._channels[instance] = ch
        here = chunk(subteam)
        if (
            here not in self._scopes and here != self.me
        ):  # a subteam off the stack (an interaction's own): heard while open
            self._apply_scope()
        for msg in self._pending.take(instance):
            ch.deliver(msg)
        return ch

    def alive(self) -> frozenset[str]:
        """Robots alive now."""
        return self.membership.alive()

    def channel_closed(self, instance: str) -> None:
        """``instance``'s channel closed: its messages from now on are late."""
        ch = self._channels.pop(instance, None)
        if ch is not None and self.rounds:
            self.rounds.release(ch.ichunk)
        self._closed_ids[instance] = None
        while len(self._closed_ids) > 16384:
            self._closed_ids.popitem(last=False)
        if ch is not None and chunk(ch.subteam) not in self._stack_chunks:
            self._apply_scope()

    # -- receiving (on the loop, one call per batch) ------------------------------------------

    def _decode(self, key: str, payload: bytes, robot: str | None) -> Message | None:
        self.counters.received += 1
        try:
            msg = self.codec.decode(payload)
        except WireError as exc:
            self.counters.malformed += 1
            _log.warning("message_dropped", key=key, reason=str(exc), malformed=self.counters.malformed)
            return None
        if robot is not None and msg.sender != robot:
            self.counters.spoofed += 1
            _log.warning("message_dropped", key=key, reason=f"sender {msg.sender!r} does not match key")
            return None
        return msg

    def on_team(self, batch: list[Received]) -> None:
        """Team traffic off the wire, one batch (a message that cannot be handled never costs the others)."""
        for key, payload, _, extra in batch:
            try:
                self._dispatch(key, payload, extra)
            except Exception as exc:  # one message that cannot be handled never costs the others
                self._failed(key, exc)

    def at_home(self, robots: set[str]) -> bool:
        """Whether every one of ``robots`` is served by this bus's carrier (a hub): their messages
        reach this bus on the loop, never on zenoh's thread, so a round would hold nothing."""
        return self._carrier is not None and self._carrier.holds(robots)

    def _failed(self, key: str, exc: Exception) -> None:
        self.counters.errors += 1
        with contextlib.suppress(Exception):  # not even when logging itself fails
            _log.error("message_failed", key=key, error=repr(exc), errors=self.counters.errors)

    def _dispatch(self, key: str, payload: bytes, extra: bytes | None = None) -> None:
        parsed = self.keys.parse_team(key)
        if parsed is None or (parsed.to and parsed.to != self.me):
            self.counters.malformed += 1
            return
        msg = self._decode(key, payload, parsed.robot)
        if msg is not None:
            self._accept(parsed, msg, key, payload, extra)

    def take(self, parsed: TeamKey, msg: Message, key: str, payload: bytes, extra: bytes | None) -> None:
        """A message another member of this bus's hub sent, parsed and decoded once for all of its
        recipients (well formed, for this robot, its sender the one its key names)."""
        self.counters.received += 1
        try:
            self._accept(parsed, msg, key, payload, extra)
        except Exception as exc:
            self._failed(key, exc)

    def take_run(self, run: Run) -> int:
        """A run of messages other members of this bus's hub sent to all (its own left out); how
        many this bus took. Into the channel at once when it is open and nothing needs a look one
        message at a time (a round open, a copy sent again, a full channel, another codec); else
        each message as :meth:`take` (or, with another codec, :meth:`on_team`) would."""
        mine = run.of.get(self, ())
        msgs, pairs, digests = run.msgs, run.pairs, run.digests
        if len(mine) == 1:  # its own vote, say: the others' go in
            i = mine[0]
            msgs, pairs, digests = msgs[:i] + msgs[i + 1 :], pairs[:i] + pairs[i + 1 :], digests[:i] + digests[i + 1 :]
        elif mine:
            keep = [i for i in range(len(msgs)) if i not in mine]
            msgs, pairs, digests = [msgs[i] for i in keep], [pairs[i] for i in keep], [digests[i] for i in keep]
        if not msgs:
            return 0  # only its own messages: nothing to take, no one to wake
        ch = self._channels.get(run.instance)
        if (
            ch is None
            or run.resent
            or (self.membership.any_out() and any(self.membership.is_out(s) for _, s in pairs))
            or self.rounds.open
            or run.codec is not self.codec
            or len(ch._items) + len(msgs) > ch._capacity
        ):
            for i, (key, data, _, extra) in enumerate(run.items):
                if i in mine:
                    continue
                if run.codec is self.codec:
                    self.take(run.keys[i], run.msgs[i], key, data, extra)
                else:
                    self.on_team([run.items[i]])
            return len(msgs)
        self.counters.received += len(msgs)
        by_tag = self.counters.received_by_tag
        by_tag[run.tag] = by_tag.get(run.tag, 0) + len(msgs)
        ch.digests.update(digests)
        ch.deliver_all(msgs, pairs)
        return len(msgs)

    def _accept(self, parsed: TeamKey, msg: Message, key: str, payload: bytes, extra: bytes | None) -> None:
        """A decoded team message whose key checked out: to the world model (an inform), to its
        channel, to pending (its channel not open yet), or counted late or duplicate; one from a
        robot the team dropped for the mission is counted and ignored."""
        if self.membership.is_out(msg.sender):
            self.counters.from_dropped += 1
            return
        if isinstance(msg, Inform):
            if msg.sender == self.robot:
                self.counters.spoofed += 1
                _log.warning("message_dropped", key=key, reason="an inform under this robot's own key, not sent by it")
                return
            seq, resent = seq_of(extra)
            facts = self._inform_order.fresh(msg.sender, seq, msg.facts, resent=resent)
            self.counters.stale = self._inform_order.stale
            if len(facts) == len(msg.facts):
                self.events.inform(parsed.subteam, msg)
            elif facts:
                self.events.inform(parsed.subteam, msgspec.structs.replace(msg, facts=facts))
            return
        if isinstance(msg, AlarmMessage):  # an alarm or an ack: to the kernel at once, never to a channel
            if msg.sender != self.robot:
                self.events.alarm(msg)
            return
        tag, step = message_tag(type(msg))
        by_tag = self.counters.received_by_tag
        by_tag[tag] = by_tag.get(tag, 0) + 1
        ch = self._channels.get(msg.instance)
        if ch is not None:
            digest = hash(payload)
            if digest in ch.digests and extra == RESENT:
                self.counters.duplicates += 1
                return
            ch.digests.add(digest)
            ch.deliver(msg, tag)
            if self.rounds.open:
                held = self.rounds.passed(ch.ichunk, step, parsed.robot)  # the sender is its key's chunk
                if held:
                    self.on_team(held)
        elif msg.instance in self._closed_ids:
            self.counters.late += 1
        elif extra == RESENT and self._pending.has(msg):
            self.counters.duplicates += 1
        else:
            self._pending.add(msg)
            self.counters.evicted = self._pending.evicted

    def loopback(self, ch: BusChannel, msg: Message, tag: str, step: str) -> None:
        """Deliver this robot's own message of ``ch`` (of this tag and key chunk) as if it had come
        back from zenoh."""
        ch.deliver(msg, tag)
        if self.rounds.open:
            held = self.rounds.passed(ch.ichunk, step, self.me)
            if held:
                self.on_team(held)

    def members_changed(self) -> None:
        """Every open channel hears the membership as it is now."""
        alive = self.membership.alive()
        for ch in list(self._channels.values()):
            held = self.rounds.release(ch.ichunk) if self.rounds else []
            if held:  # a round cut short: what it holds goes first, then the news
                self.on_team(held)
            ch.deliver(MembersChanged(alive))

    def on_states(self, batch: list[Received]) -> None:
        """Robot states off the wire, one batch."""
        for key, payload, deleted, _ in batch:
            if deleted:
                continue
            self.counters.state_received += 1
            msg = self._decode(key, payload, self.keys.robot_of(key))
            if isinstance(msg, RobotState):
                if msg.status in FINAL:
                    self.counters.state_final += 1
                self.events.state(msg)

    def on_commits(self, batch: list[Received]) -> None:
        """Teammates' commits meant for this robot, one batch: each to the owner."""
        for key, payload, deleted, _ in batch:
            if deleted:
                continue
            self.counters.commits_received += 1
            msg = self._decode(key, payload, self.keys.robot_of(key))
            if isinstance(msg, Commits):
                self.events.commits(msg)

    def on_marks(self, batch: list[Received]) -> None:
        """Teammates' marks off the wire (:meth:`mark`), one batch: each new one to the owner."""
        for key, _, deleted, _ in batch:
            parsed = self.keys.parse_mark(key)
            if deleted or parsed is None or parsed[0] == self.me:
                continue
            self.counters.marks_received += 1
            self.events.mark(*parsed)
