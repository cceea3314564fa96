"""One agent's connection to the team: channels for decisions, informs, state, membership.

The bus subscribes to what is sent to all and to this robot's own inbox, and dispatches
in-process by decision instance, so a message that arrives before this robot reaches the point is
kept until the instance opens (bounded per sender, :class:`~bite.bus.pending.Pending`). Messages of
closed instances are ignored. What this robot sent lately is kept and sent again to a teammate
whose liveliness token comes back after vanishing (an outage or a cut link), and copies already
received are dropped (:mod:`bite.bus.resend`). Losing the router is told apart from losing
teammates: when tokens vanish while this client has no router, the bus is *cut off*
(``cut_off``, ``on_cut_off``) and keeps the membership it had, so decisions made meanwhile see the
team they would have seen; once it reconnects, a liveliness query says who really left. A
message that is too large, malformed, or whose sender disagrees with its key is counted, logged
and dropped; it never ends a subscription.

Lifecycle: ``await bus.start()`` opens the session (in a thread), declares the subscribers and the
liveliness token; ``await bus.close()`` undeclares everything and closes the session. Use it as
``async with Bus(...) as bus``. With ``BusConfig(share_session=True)`` the buses of one process
share one session and hand each other their team traffic in Python (:mod:`bite.bus.hub`).
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import partial
from typing import Any

import msgspec
import structlog
import zenoh

from ..errors import ClosedError, DuplicateRobotError, RouterUnreachable, WireError
from ..kernel.interaction import MembersChanged
from .bridge import Received, Relay
from .channel import BusChannel, message_tag
from .claim import Claim
from .hub import Hub, Run, shares
from .hub import join as join_hub
from .keyexpr import Keys, TeamKey, chunk
from .liveliness import ALIVE_PENDING, Liveliness
from .membership import Membership
from .messages import AlarmMessage, Codec, DecisionRecord, Inform, Message, RobotState
from .pending import Pending
from .resend import RESENT, InformOrder, SentLog, seq_bytes, seq_of
from .rounds import Rounds
from .session import BusConfig, close_session, open_session

__all__ = ["Bus", "BusCounters"]

_log = structlog.get_logger("bite.bus")

PUBLISHER_SETTLE = 1.0  # seconds before a new publisher's matching status is trusted to skip a put (see Bus._put)


@dataclass
class BusCounters:
    """What went through the bus (readable at any time)."""

    sent: int = 0  # coordination traffic: decisions and informs
    sent_bytes: int = 0
    state_sent: int = 0  # monitoring traffic: robot states
    state_bytes: int = 0
    received: int = 0  # every message decoded (team traffic and states)
    state_received: int = 0  # of which robot states
    malformed: int = 0
    spoofed: int = 0
    late: int = 0
    evicted: int = 0
    overflow: int = 0
    resent: int = 0  # copies this robot put again after a teammate came back
    duplicates: int = 0  # copies received again that were already here (dropped)
    stale: int = 0  # facts of an inform that came late, under a newer value from the same sender
    errors: int = 0  # messages whose handling raised (counted, logged, skipped)
    unheard: int = 0  # puts skipped while no subscriber matched (decision records; still counted as sent)
    from_dropped: int = 0  # team messages from a robot dropped for the mission (ignored)
    members_dropped: int = 0  # liveliness events the relay dropped (the loop lagged); membership asked anew
    by_tag: dict[str, int] = field(default_factory=dict)  # coordination messages sent, by type
    received_by_tag: dict[str, int] = field(default_factory=dict)  # decision messages decoded, by type


class _Heard:
    """Whether any subscriber matches a publisher, as zenoh last said, read without calling zenoh.

    Zenoh tells a matching listener when the status changes, never the status it starts with,
    and learns of a new publisher's subscribers from the router a moment after it is declared
    (sending everything meanwhile). So a publisher counts as heard until ``PUBLISHER_SETTLE``
    has passed; then its status is read once, and the listener keeps it from there.
    """

    __slots__ = ("_lock", "_pub", "heard", "listener", "settle_at")

    def __init__(self, pub: zenoh.Publisher) -> None:
        self._pub: Any = pub  # Any: the stub says its matching status is a bool (it has .matching) and
        # leaves undeclare untyped
        self._lock = threading.Lock()  # the one read and the listener's news never cross
        self.heard: bool | None = None  # None: not read yet
        self.settle_at = time.monotonic() + PUBLISHER_SETTLE
        self.listener: Any = pub.declare_matching_listener(self._changed)

    def _changed(self, status: Any) -> None:  # on zenoh's thread
        with self._lock:
            self.heard = bool(status.matching)

    def now(self) -> bool:
        """Whether a put now may reach a subscriber."""
        heard = self.heard
        if heard is None:
            if time.monotonic() < self.settle_at:
                return True
            with self._lock:  # a change reported meanwhile is not overwritten by an older read
                if self.heard is None:
                    self.heard = bool(self._pub.matching_status.matching)
                heard = self.heard
        return heard


class Bus:
    """Zenoh traffic of one robot in one mission."""

    def __init__(
        self,
        mission: str,
        robot: str,
        config: BusConfig,
        *,
        pending_limit: int = 4096,
        pending_per_sender: int = 512,
        channel_capacity: int = 1024,
        codec: Codec | None = None,
        resend_keep_s: float = 60.0,
    ) -> None:
        self.mission = mission
        self.robot = robot
        self._me = chunk(robot)  # this robot's key chunk (its inbox, its own messages' keys)
        self.config = config
        self.keys = Keys(mission)
        self.codec = codec or Codec()
        self.counters = BusCounters()
        self.membership = Membership()
        self.on_inform: Callable[[str, Inform], None] | None = None
        self.on_alarm: Callable[[AlarmMessage], None] | None = None  # an interrupt's alarm or ack (bite.bus.alarms)
        self.on_state: Callable[[RobotState], None] | None = None
        self.on_duplicate: Callable[[str], None] | None = None  # another agent claimed this robot earlier
        self.duplicate_of: str | None = None
        self._claim: Claim | None = None
        self._capacity = channel_capacity
        self._channels: dict[str, BusChannel] = {}
        self._pending = Pending(pending_limit, pending_per_sender, known=self.membership.has)
        self.sent_log = SentLog(resend_keep_s)
        self._inform_order = InformOrder()
        self._inform_seq = time.time_ns()  # increasing across restarts of this robot's agent
        self.on_cut_off: Callable[[bool], None] | None = None
        self.on_vanish: Callable[[str], None] | None = None  # a token vanished (before it settles)
        self.on_link_lost: Callable[[], None] | None = None  # zenoh closed this client's link to its router
        self.liveliness = Liveliness(self)  # tokens lost and back, this client cut off (bite.bus.liveliness)
        self.rounds = Rounds()  # collected on zenoh's side, handed to the loop whole
        self._closed_ids: collections.OrderedDict[str, None] = collections.OrderedDict()
        self._session: zenoh.Session | None = None
        self._entities: list[Any] = []
        # (key, high, remote) -> the publisher of a fixed key, and who hears it (an unheard key's; see _put)
        self._publishers: dict[tuple[str, bool, bool], tuple[Any, _Heard | None]] = {}  # Any: see _Heard
        self._decision_key = ""  # made at the first decision (the keys change when the bus joins a hub)
        self._relay: Relay | None = None
        self._hub: Hub | None = None  # the process's shared session, with share_session (bite.bus.hub)
        self._token: Any = None
        self._started = False

    async def __aenter__(self) -> Bus:
        await self.start()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    async def start(self, *, monitor_states: bool = False, token: bool = True, connect_within: float = 30.0) -> None:
        """Open the session, subscribe, and declare this robot alive.

        A router that is not up yet (nothing answers) is retried with backoff for ``connect_within``
        seconds (an agent may start before its router); then RouterUnreachable names the endpoints
        tried. A router that answers but refuses, or a bad setup, fails at once.
        """
        loop = asyncio.get_running_loop()
        deadline = loop.time() + connect_within
        backoff = 0.2
        while True:
            try:
                self._session = await self._open()
                break
            except RouterUnreachable as exc:  # nothing answers yet; a refusal or a bad setup is not retried
                if self.config.mode != "client" or loop.time() + backoff > deadline:
                    raise
                log = _log.warning if backoff == 0.2 else _log.debug  # say it once, not at every retry
                log("router_unreachable_retrying", error=str(exc), retry_for_s=connect_within)
                await asyncio.sleep(backoff)
                backoff = min(2.0, backoff * 2)
        s = self._session
        # what is sent to all and this robot's own inbox: ballots meant for another member never come here
        # (on zenoh's thread: a relay, not a reader thread of ours, so no thread wakes per message)
        if self._hub is not None:  # the hub's subscribers hear for every bus of this process
            try:
                self._hub.attach(self)
            except DuplicateRobotError:
                await self.close()
                raise
        else:
            self._relay = Relay(loop, self._on_team, sort=self.rounds.sort, on_drop=self._overflowed)
            for expr in self.keys.heard_by(self.robot):
                self._entities.append(s.declare_subscriber(expr, self._relay))
        # zenoh says when this client's transport to its router closes, even if it reconnects at once
        self._entities.append(s.info.declare_transport_events_listener(partial(self.liveliness.transport_thread, loop)))
        # liveliness and states through relays too: no reader thread of ours waits (and wakes) for them
        live = self.liveliness
        relay = Relay(loop, live.on_alive, max_pending=ALIVE_PENDING, on_drop=partial(live.dropped_thread, loop))
        alive = s.liveliness().declare_subscriber(self.keys.alive_all(), relay, history=True)
        self._entities.append(alive)
        if monitor_states and self._hub is not None:
            self._hub.watch_states(self)
        elif monitor_states:  # droppable: when the loop lags, the oldest go first
            self._entities.append(
                s.declare_subscriber(self.keys.state_all(), Relay(loop, self._on_states, max_pending=256, ring=True))
            )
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

    async def _open(self) -> zenoh.Session:
        """A session of this bus's own, or the process's shared one (:func:`~bite.bus.hub.shares`)."""
        if not shares(self.config):
            return await asyncio.to_thread(open_session, self.config)
        self._hub = await join_hub(self.mission, self.config)
        assert self._hub.session is not None
        self.keys = self._hub.keys  # parsed once for every bus of the hub
        if type(self.codec) is Codec:  # decoded once too (a codec of another kind stays this bus's own)
            self.codec = self._hub.codec(self.codec.max_bytes)
        return self._hub.session

    def _duplicate(self, earlier: str) -> None:
        self.duplicate_of = earlier
        _log.error("duplicate_robot", robot=self.robot, earlier_claim=earlier)
        if self.on_duplicate is not None:
            self.on_duplicate(earlier)

    @property
    def session(self) -> zenoh.Session:
        """The open zenoh session (for tools that measure the transport beside the bus)."""
        if self._session is None:
            raise ClosedError("the bus is closed")
        return self._session

    @property
    def cut_off(self) -> bool:
        """True while this client has lost its router: membership is held as it was
        (:mod:`bite.bus.liveliness`)."""
        return self.liveliness.cut_off

    def _present(self, key: str) -> bool:
        """True when some session already holds liveliness token ``key`` (blocking, bounded)."""
        assert self._session is not None
        replies = self._session.liveliness().get(key, timeout=1.0)
        return any(r.ok is not None for r in replies)

    async def close(self) -> None:
        """Undeclare everything and close the session (idempotent, bounded)."""
        if self._session is None:
            return
        session, self._session = self._session, None
        if self._hub is not None:
            self._hub.detach(self)
        if self._claim is not None:
            self._claim.close()
        self.liveliness.close()
        for ch in list(self._channels.values()):
            ch.closed = True
        try:
            if self._token is not None:
                self._token.undeclare()
            for pub, heard in self._publishers.values():
                if heard is not None:
                    heard.listener.undeclare()
                pub.undeclare()
            for e in self._entities:
                e.undeclare()
            self._publishers.clear()
        except zenoh.ZError as exc:
            _log.warning("undeclare_failed", error=str(exc))
        if self._hub is not None:  # the last bus out closes the shared session
            hub, self._hub = self._hub, None
            await hub.leave(self)
        else:
            await asyncio.to_thread(close_session, session)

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
        see :meth:`_put`); ``tag``: the message's, when the caller has it at hand; ``express``:
        sent at once, not batched with what follows (an interrupt's alarm)."""
        if self._session is None:
            raise ClosedError("the bus is closed")
        data = self.codec.encode(message)
        high = priority == "high"
        self._put(
            key, data, high=high, remote=remote, attachment=attachment, fixed=fixed, unheard=unheard, express=express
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

    def _put(
        self,
        key: str,
        data: bytes,
        *,
        high: bool,
        remote: bool = False,
        attachment: bytes | None = None,
        fixed: bool = False,
        unheard: bool = False,
        express: bool = False,
    ) -> None:
        """Put ``data`` under ``key``; ``fixed``: a key this robot puts under again and again (its
        state, its decisions, its informs), sent through a publisher declared once, which is
        cheaper per put and puts nothing on the wire while no subscriber matches.

        ``unheard`` (with ``fixed``): a key often without any subscriber (decision records, heard
        only while a monitor runs): a put is skipped while zenoh says no subscriber matches (see
        :class:`_Heard`), so it costs nothing instead of a call into zenoh (some 20 us of the
        caller's CPU after the loop was idle, the same to read the matching status)."""
        assert self._session is not None
        if self._hub is not None and self._hub.send(self, key, data, attachment, remote):
            remote = True  # team traffic: the hub hands it to this process's buses, zenoh to the rest
            if not self._hub.afar(self, key):
                return  # no one outside this process hears it
        try:
            fix = self._publishers.get((key, high, remote)) if fixed else None
            if fix is not None:
                pub, heard = fix
                if heard is None or heard.now():
                    pub.put(data, attachment=attachment)
                else:
                    self.counters.unheard += 1
                return
            prio = zenoh.Priority.DATA_HIGH if high else zenoh.Priority.DATA_LOW
            congestion = zenoh.CongestionControl.BLOCK if high else zenoh.CongestionControl.DROP
            where = zenoh.Locality.REMOTE if remote else zenoh.Locality.ANY
            if fixed:
                pub = self._session.declare_publisher(
                    key, priority=prio, congestion_control=congestion, allowed_destination=where
                )
                self._publishers[(key, high, remote)] = (pub, _Heard(pub) if unheard else None)
                pub.put(data, attachment=attachment)
            else:
                self._session.put(
                    key,
                    data,
                    priority=prio,
                    congestion_control=congestion,
                    allowed_destination=where,
                    attachment=attachment,
                    express=express or None,
                )
        except zenoh.ZError as exc:
            raise ClosedError(f"put on {key} failed: {exc}") from None

    def inform(self, subteam: str, message: Inform, *, priority: str = "high") -> None:
        """Send facts to ``subteam`` (Algorithm 2 uses high priority, helpful ones low), numbered so
        that a copy sent again after an outage never overrides a newer value."""
        self._inform_seq += 1
        key = self.keys.inform(subteam, self.robot)
        # not to this session: an inform heard under this robot's own key is then someone else's
        self.publish(key, message, priority=priority, remote=True, attachment=seq_bytes(self._inform_seq), fixed=True)

    def publish_state(self, state: RobotState, *, final: bool = False) -> None:
        """Publish this robot's state for monitors and teammates: low priority and droppable, but a
        final state (done, failed, stopped) goes reliably at high priority (and is sent again to a
        teammate that was out of reach). Not to this session's own state subscriber: nothing here
        reads its own state, and hearing it back woke an idle agent once a second for nothing."""
        self.publish(
            self.keys.state(self.robot),
            state,
            priority="high" if final else "low",
            monitoring=True,
            keep=final,
            fixed=True,
            remote=True,
        )

    def resend(self, since: float) -> int:
        """Put again what this robot sent since monotonic time ``since``; how many."""
        if self._session is None:
            return 0
        again = self.sent_log.since(since)
        for s in again:
            seq, _ = seq_of(s.attachment)
            mark = RESENT if seq is None else seq_bytes(seq, resent=True)
            self._put(s.key, s.data, high=s.high, remote=True, attachment=mark)
        self.counters.resent += len(again)
        return len(again)

    def publish_decision(self, record: DecisionRecord) -> None:
        """Publish what this robot committed for one decision instance, reliably."""
        key = self._decision_key
        if not key:
            key = self._decision_key = self.keys.decision(self.robot)
        self.publish(key, record, priority="high", monitoring=True, fixed=True, unheard=True)

    # -- channels (the kernel's ChannelFactory) -------------------------------------------------

    def open(self, subteam: str, instance: str) -> BusChannel:
        """A channel for ``instance``; messages that arrived early are delivered first."""
        ch = BusChannel(self, subteam, instance, self._capacity)
        self._channels[instance] = ch
        for msg in self._pending.take(instance):
            ch.deliver(msg)
        return ch

    def alive(self) -> frozenset[str]:
        """Robots alive now."""
        return self.membership.alive()

    def _close_channel(self, instance: str) -> None:
        ch = self._channels.pop(instance, None)
        if ch is not None and self.rounds:
            self.rounds.release(ch.ichunk)
        self._closed_ids[instance] = None
        while len(self._closed_ids) > 16384:
            self._closed_ids.popitem(last=False)

    def _overflowed(self, n: int) -> None:
        self.counters.overflow += n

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

    def _on_team(self, batch: list[Received]) -> None:
        for key, payload, _, extra in batch:
            try:
                self._dispatch(key, payload, extra)
            except Exception as exc:  # one message that cannot be handled never costs the others
                self._failed(key, exc)

    def _at_home(self, robots: set[str]) -> bool:
        """Whether every one of ``robots`` is a member of this bus's hub: their messages reach this
        bus on the loop, from the hub, never on zenoh's thread, so a round would hold nothing."""
        return self._hub is not None and self._hub.holds(robots)

    def _failed(self, key: str, exc: Exception) -> None:
        self.counters.errors += 1
        with contextlib.suppress(Exception):  # not even when logging itself fails
            _log.error("message_failed", key=key, error=repr(exc), errors=self.counters.errors)

    def _dispatch(self, key: str, payload: bytes, extra: bytes | None = None) -> None:
        parsed = self.keys.parse_team(key)
        if parsed is None or (parsed.to and parsed.to != self._me):
            self.counters.malformed += 1
            return
        msg = self._decode(key, payload, parsed.robot)
        if msg is not None:
            self._accept(parsed, msg, key, payload, extra)

    def _take(self, parsed: TeamKey, msg: Message, key: str, payload: bytes, extra: bytes | None) -> None:
        """A message another member of this bus's hub sent, parsed and decoded once for all of its
        recipients (well formed, for this robot, its sender the one its key names)."""
        self.counters.received += 1
        try:
            self._accept(parsed, msg, key, payload, extra)
        except Exception as exc:
            self._failed(key, exc)

    def _take_run(self, run: Run) -> int:
        """A run of messages other members of this bus's hub sent to all (its own left out); how
        many this bus took. Into the channel at once when it is open and nothing needs a look one
        message at a time (a round open, a copy sent again, a full channel, another codec); else
        each message as :meth:`_take` (or, with another codec, :meth:`_on_team`) would."""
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
                    self._take(run.keys[i], run.msgs[i], key, data, extra)
                else:
                    self._on_team([run.items[i]])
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
            if self.on_inform is not None:
                seq, resent = seq_of(extra)
                facts = self._inform_order.fresh(msg.sender, seq, msg.facts, resent=resent)
                self.counters.stale = self._inform_order.stale
                if len(facts) == len(msg.facts):
                    self.on_inform(parsed.subteam, msg)
                elif facts:
                    self.on_inform(parsed.subteam, msgspec.structs.replace(msg, facts=facts))
            return
        if isinstance(msg, AlarmMessage):  # an alarm or an ack: to the kernel at once, never to a channel
            if self.on_alarm is not None and msg.sender != self.robot:
                self.on_alarm(msg)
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
                    self._on_team(held)
        elif msg.instance in self._closed_ids:
            self.counters.late += 1
        elif extra == RESENT and self._pending.has(msg):
            self.counters.duplicates += 1
        else:
            self._pending.add(msg)
            self.counters.evicted = self._pending.evicted

    def _loopback(self, ch: BusChannel, msg: Message, tag: str, step: str) -> None:
        """Deliver this robot's own message of ``ch`` (of this tag and key chunk) as if it had come
        back from zenoh."""
        ch.deliver(msg, tag)
        if self.rounds.open:
            held = self.rounds.passed(ch.ichunk, step, self._me)
            if held:
                self._on_team(held)

    def _notify_channels(self) -> None:
        """Every open channel hears the membership as it is now."""
        alive = self.membership.alive()
        for ch in list(self._channels.values()):
            held = self.rounds.release(ch.ichunk) if self.rounds else []
            if held:  # a round cut short: what it holds goes first, then the news
                self._on_team(held)
            ch.deliver(MembersChanged(alive))

    def _on_states(self, batch: list[Received]) -> None:
        for key, payload, deleted, _ in batch:
            if deleted:
                continue
            self.counters.state_received += 1
            msg = self._decode(key, payload, self.keys.robot_of(key))
            if isinstance(msg, RobotState) and self.on_state is not None:
                self.on_state(msg)
