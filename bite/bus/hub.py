"""One zenoh session for the buses of one process: an in-process team talks in Python.

When one process runs a whole team (``bite run``'s in-process agents, the in-process benchmark),
a session per robot makes zenoh fan every message out to every session of the same interpreter:
with 50 agents, one all-to-all vote is 2,450 callbacks into Python. A :class:`Hub` lets the buses
of one event loop with the same mission and connection settings (``BusConfig(share_session=True)``)
share one session instead:

- the session is opened by the first bus that starts and closed when the last one closes
  (reference counted; :func:`join` and :meth:`Hub.release`);
- the team traffic the members hear comes in through the hub's subscribers (one per subteam some
  member belongs to now, :meth:`Hub.scope`, and one inbox subscriber per member, all with one
  callback): each sample is converted once and routed to its members (an inbox key to its
  recipient only, the rest to the members of its subteam), through each member's own round
  sorting (:meth:`Rounds.sort`) and :meth:`~bite.bus.port.Member.on_team`, so pending, dedupe,
  rounds and counters work as with a session of its own; one hand-off to the loop serves every
  member; a member that joins a subteam asks what was sent there before (:mod:`bite.bus.replay`:
  the hub's queryable of that subteam answers for its other members);
- a member's team put goes to zenoh for other processes only (``Locality.REMOTE``: monitors, taps
  and remote teammates still get it) and, in Python, to the other members that would have heard
  it (the members of the message's subteam): queued in send order and handed over by
  ``loop.call_soon`` (never inside the sender's call),
  each message decoded and checked once for all of them; consecutive messages to all of one
  decision instance and type (a round's votes, put in one turn of the loop) reach each member in
  one call (:class:`Run`, :meth:`~bite.bus.port.Member.take_run`), and a round whose senders are all members is
  never opened (their messages never arrive on zenoh's thread, so it would hold nothing);
  while no other session subscribes to the team's traffic (zenoh's matching status of a publisher
  that never puts) and every teammate alive is in the hub, it does not go to zenoh at all;
- robot states go the same way for the members that watch them (``start(states=True)``): one
  state subscriber per subteam, and a member's state reaches the members of the subteam it was
  published for (and itself, as zenoh would deliver it) in Python, with no reader thread per bus
  woken by every state;
- the members share one key parser and one codec (:mod:`bite.bus.shared`): a message handed to
  49 members is parsed and decoded once;
- everything else stays per member on the shared session: liveliness tokens (one per robot), the
  liveliness subscribers, claims, transport events, publishers; decision records go through
  zenoh as they are. A second bus for a robot already in the hub is refused with
  :class:`~bite.errors.DuplicateRobotError`.

A TLS configuration with a client certificate is never shared: each robot's identity is its own
session, which the router's ACL tells apart. Such a config opens a session of its own (the bus
falls back to today's path: :func:`shares`).
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import threading
from collections.abc import Iterable
from typing import Any

import structlog
import zenoh

from ..errors import ClosedError, DuplicateRobotError
from .bridge import Received, Relay, direct
from .keyexpr import TeamKey, chunk
from .messages import Inform, Message
from .port import Member
from .publishers import Publishers
from .replay import Replay
from .resend import RESENT
from .session import BusConfig, close_session, open_session
from .shared import SharedCodec, SharedKeys

__all__ = ["Hub", "Run", "hubs", "join", "shares"]

_log = structlog.get_logger("bite.bus.hub")

MAX_PENDING = 4096  # per member: what waits for the loop beyond this is dropped (a callback cannot block)

_Key = tuple[int, str, tuple[Any, ...]]
_hubs: dict[_Key, Hub] = {}


def shares(config: BusConfig) -> bool:
    """True when a bus of ``config`` joins a hub: asked for, and no per-robot certificate."""
    return config.share_session and "transport/link/tls/connect_certificate" not in config.extra


def _settings(c: BusConfig) -> tuple[Any, ...]:
    """What makes two configs open the same session (``extra`` is a dict: not hashable as it is)."""
    extra = json.dumps(dict(c.extra), sort_keys=True, default=str)
    return (c.mode, c.connect, c.listen, c.multicast, c.lease_ms, c.config_file, extra)


def hubs() -> int:
    """How many hubs are open in this process (for tests and diagnostics)."""
    return len(_hubs)


async def join(mission: str, config: BusConfig) -> Hub:
    """The hub of this loop for ``mission`` and ``config``, its session opened by the first caller
    (in a thread; errors of opening reach every caller waiting for it). Pair with :meth:`Hub.release`."""
    loop = asyncio.get_running_loop()
    key = (id(loop), mission, _settings(config))  # the hub holds its loop: the id is not reused
    hub = _hubs.get(key)
    if hub is None:
        hub = _hubs[key] = Hub(loop, key, config)
    hub.refs += 1
    opened = False
    try:
        async with hub.opening:
            if hub._session is None:
                hub._session = await asyncio.to_thread(open_session, config)
                _log.info("hub_opened", mission=mission, endpoints=list(config.connect))
        opened = True
    finally:
        if not opened:  # it failed, or this caller was cancelled waiting: its reference goes
            hub.refs -= 1
            if hub.refs == 0 and hub._session is None and _hubs.get(key) is hub:
                del _hubs[key]
    return hub


class Hub:
    """The shared session of the buses of one loop, mission and config, and the routing among them
    (the session side of its members: a :class:`~bite.bus.port.Carrier`)."""

    def __init__(self, loop: asyncio.AbstractEventLoop, key: _Key, config: BusConfig) -> None:
        self.loop = loop
        self.config = config
        self.refs = 0
        self.opening = asyncio.Lock()
        self._session: zenoh.Session | None = None
        self.keys = SharedKeys(key[1])
        self._codecs: dict[int, SharedCodec] = {}  # by max_bytes
        self._key = key
        self._members: dict[str, Member] = {}  # key chunk -> member; replaced whole, read on zenoh's thread
        self._inboxes: dict[str, Any] = {}  # key chunk -> that member's inbox subscriber
        self._publishers: dict[Member, Publishers] = {}
        self._scopes: dict[Member, frozenset[str]] = {}  # each member's subteams (chunks)
        # subteam chunk -> its members; replaced whole, read on zenoh's thread
        self._in: dict[str, tuple[Member, ...]] = {}
        self._declared: dict[str, list[Any]] = {}  # subteam chunk -> its subscribers and queryable
        self._state_subs: dict[str, Any] = {}  # subteam chunk -> its state subscriber (while anyone watches)
        self._prefix = ""
        self._watchers: dict[str, Member] = {}  # members that watch states (key chunk -> member); replaced whole
        self._every: dict[str, Member] = {}  # of which those that watch every robot's state (monitors)
        self._every_sub: Any = None
        self._state_root = ""  # bite/<mission>/robot/
        self._lock = threading.Lock()
        self._incoming: dict[Member, list[Received]] = {}  # team traffic from zenoh, waiting for the loop
        self._incoming_states: dict[Member, list[Received]] = {}
        self._outgoing: list[tuple[Member, str, bytes, bytes | None, bool, bool]] = []  # members' puts, in order
        self._robots: frozenset[str] = frozenset()  # the members' robot ids
        self._probe: Any = None  # a publisher on the team's keys that never puts: who listens afar
        self._listener: Any = None
        self._afar = True  # some other session subscribes to team traffic (assumed until zenoh says)
        self._afar_said = False
        self._replay: Replay | None = None
        self._answers: dict[Member, Relay] = {}  # each member's way to the loop for answers to its questions
        self.kept_home = 0  # team puts not sent to zenoh, no one outside this process hearing them
        self.remote = 0  # samples that came in from zenoh
        self.local = 0  # deliveries made in Python from one member to another
        self.dropped = 0

    @property
    def session(self) -> zenoh.Session:
        """The shared session (ClosedError once the last member left)."""
        if self._session is None:
            raise ClosedError("the hub's session is closed")
        return self._session

    def codec(self, max_bytes: int) -> SharedCodec:
        """The members' shared codec for messages of at most ``max_bytes``."""
        c = self._codecs.get(max_bytes)
        if c is None:
            c = self._codecs[max_bytes] = SharedCodec(max_bytes)
        return c

    def attach(self, member: Member) -> None:
        """Route ``member``'s team traffic through the hub (its inbox subscriber is declared here)."""
        session = self.session
        me = member.me
        if me in self._members:
            raise DuplicateRobotError(
                f"robot {member.robot!r} is already running in mission {member.mission!r} in this process "
                "(give this one another --robot)"
            )
        if not self._prefix:
            self._prefix = member.keys.team_all()[:-2]  # bite/<mission>/team/
            self._state_root = member.keys.state_all().split("/*/", 1)[0] + "/"
            self._watch_afar(member.keys.team_all())
            self._replay = Replay(self.loop, session, self.keys, lambda: self._members.values(), self._answer_sink)
        self._inboxes[me] = session.declare_subscriber(member.keys.inbox_of(member.robot), self._on_sample)
        self._publishers[member] = Publishers(session)
        self._scopes[member] = frozenset()
        self._members = {**self._members, me: member}
        self._robots = self._robots | {member.robot}

    def _answer_sink(self, member: Member) -> Relay:
        sink = self._answers.get(member)
        if sink is None:
            sink = self._answers[member] = Relay(self.loop, member.on_team)
        return sink

    def scope(self, member: Member, subteams: Iterable[str]) -> list[str]:
        """Make ``member``'s subteams these: the hub subscribes to a subteam while a member belongs
        to it, and hands its traffic to those members only; the subteams added."""
        want = frozenset(chunk(s) for s in subteams)
        had = self._scopes.get(member, frozenset())
        if want == had or member.me not in self._members:
            return []
        self._scopes[member] = want
        added, gone = sorted(want - had), sorted(had - want)
        for s in gone:
            left = tuple(m for m in self._in.get(s, ()) if m is not member)
            self._in = {k: v for k, v in self._in.items() if k != s} if not left else {**self._in, s: left}
            if not left:
                _undeclare(*self._declared.pop(s, []))
                sub = self._state_subs.pop(s, None)
                if sub is not None:
                    _undeclare(sub)
        for s in added:
            if s not in self._declared:
                assert self._replay is not None
                subs = [self.session.declare_subscriber(k, self._on_sample) for k in member.keys.scope(s)]
                self._declared[s] = [*subs, self._replay.answer(s)]
            self._in = {**self._in, s: (*self._in.get(s, ()), member)}
        self._watch_scopes()
        for s in added:
            assert self._replay is not None
            self._replay.ask(member, s)
        return added

    def _watch_afar(self, team_all: str) -> None:
        """Learn whether any other session subscribes to the team's traffic: a publisher on it that
        never puts, its matching status (zenoh tells it when a subscriber elsewhere appears or goes;
        it settles within milliseconds, so until 0.2 s have passed someone is assumed to listen)."""
        self._probe = self.session.declare_publisher(team_all, allowed_destination=zenoh.Locality.REMOTE)
        self._listener = self._probe.declare_matching_listener(self._on_matching)
        self.loop.call_later(0.2, self._settle_afar)

    def _on_matching(self, status: Any) -> None:  # on zenoh's thread
        self._afar, self._afar_said = bool(status.matching), True

    def _settle_afar(self) -> None:
        if not self._afar_said and self._probe is not None:
            with contextlib.suppress(zenoh.ZError):
                self._afar = bool(self._probe.matching_status.matching)

    def afar(self, member: Member, key: str) -> bool:
        """Whether ``member``'s put under ``key`` must go to zenoh too: anything but team traffic,
        and team traffic while another session subscribes to it or a teammate ``member`` counts
        alive is not in this process (a subscriber elsewhere that zenoh has not reported yet)."""
        if not key.startswith(self._prefix) or self._afar or not member.membership.within(self._robots):
            return True
        self.kept_home += 1
        return False

    def holds(self, robots: set[str]) -> bool:
        """Whether every one of ``robots`` is a member (their puts reach the others from here only)."""
        return robots <= self._robots

    def watch_states(self, member: Member, *, every: bool = False) -> None:
        """``member`` hears the states published for its subteams (``every``: every robot's, as a
        monitor), through the hub's state subscribers. Called again, it switches."""
        self._watchers = {**self._watchers, member.me: member}
        if every:
            self._every = {**self._every, member.me: member}
            if self._every_sub is None:
                self._every_sub = self.session.declare_subscriber(member.keys.state_all(), self._on_every_state)
        else:  # called again, it switches
            self._every = {k: v for k, v in self._every.items() if v is not member}
        self._watch_scopes()
        if not self._every and self._every_sub is not None:
            _undeclare(self._every_sub)
            self._every_sub = None

    def _watch_scopes(self) -> None:
        """A state subscriber for every subteam a watching member belongs to, none for the rest."""
        if not self._watchers:
            return
        every = self._every
        want = {s for s, ms in self._in.items() if any(self._watchers.get(m.me) is m and m.me not in every for m in ms)}
        for s in [s for s in self._state_subs if s not in want]:
            _undeclare(self._state_subs.pop(s))
        for s in want - self._state_subs.keys():
            self._state_subs[s] = self.session.declare_subscriber(self.keys.states_of(s), direct(self._on_state_sample))

    def detach(self, member: Member) -> None:
        """Stop routing to ``member`` (idempotent)."""
        me = member.me
        if self._members.get(me) is not member:
            return
        self.scope(member, ())
        self._members = {k: v for k, v in self._members.items() if k != me}
        self._robots = self._robots - {member.robot}
        self._watchers = {k: v for k, v in self._watchers.items() if v is not member}
        self._every = {k: v for k, v in self._every.items() if v is not member}
        self._scopes.pop(member, None)
        self._answers.pop(member, None)
        pubs = self._publishers.pop(member, None)
        if pubs is not None:
            pubs.close()
        sub = self._inboxes.pop(me, None)
        if sub is not None:
            _undeclare(sub)
        with self._lock:
            self._incoming.pop(member, None)
            self._incoming_states.pop(member, None)

    async def release(self, member: Member) -> None:
        """``member`` is done with the session; the last one out closes it (in a thread)."""
        self.detach(member)
        self.refs -= 1
        if self.refs > 0:
            return
        if _hubs.get(self._key) is self:
            del _hubs[self._key]
        if self._replay is not None:
            self._replay.close()
        probe = [self._listener, self._probe] if self._probe is not None else []
        every = [self._every_sub] if self._every_sub is not None else []
        _undeclare(*probe, *every, *self._state_subs.values(), *(e for es in self._declared.values() for e in es))
        self._declared, self._state_subs, self._every_sub, self._probe, self._listener = {}, {}, None, None, None
        session, self._session = self._session, None
        if session is not None:
            await asyncio.to_thread(close_session, session)
            _log.info(
                "hub_closed", mission=self._key[1], remote=self.remote, local=self.local, kept_home=self.kept_home
            )

    # -- from zenoh (on its thread) -----------------------------------------------------------

    def _on_state_sample(self, sample: zenoh.Sample) -> None:
        self._states_in(sample, False)

    def _on_every_state(self, sample: zenoh.Sample) -> None:
        self._states_in(sample, True)

    def _states_in(self, sample: zenoh.Sample, every: bool) -> None:
        key = str(sample.key_expr)
        item: Received = (key, sample.payload.to_bytes(), sample.kind == zenoh.SampleKind.DELETE, None)
        targets = self._every.values() if every else self._state_targets(key)
        with self._lock:
            first = not self._incoming and not self._incoming_states
            for m in targets:
                held = self._incoming_states.setdefault(m, [])
                if len(held) < MAX_PENDING:  # states are droppable: the newest comes soon
                    held.append(item)
        if first:
            self._wake()

    def _state_targets(self, key: str) -> list[Member]:
        """The members (watching states, not every robot's) of the subteam a state was published for."""
        parts = key[len(self._state_root) :].split("/")  # <robot>/state[/<subteam>]
        if len(parts) != 3:
            return []  # published for no subteam (joining): monitors only
        watchers, every = self._watchers, self._every
        return [m for m in self._in.get(parts[2], ()) if watchers.get(m.me) is m and m.me not in every]

    def _wake(self) -> None:
        try:
            self.loop.call_soon_threadsafe(self._flush_incoming)
        except RuntimeError:
            pass  # the loop is closed

    def _on_sample(self, sample: zenoh.Sample) -> None:
        attached = sample.attachment
        extra = None if attached is None else attached.to_bytes()
        item: Received = (str(sample.key_expr), sample.payload.to_bytes(), False, extra)
        self.remote += 1
        targets = self._targets(item[0])
        with self._lock:
            first = not self._incoming and not self._incoming_states
            for m in targets:
                batch = m.rounds.sort([item]) if m.rounds else [item]
                if batch:
                    held = self._incoming.setdefault(m, [])
                    if len(held) >= MAX_PENDING:
                        self.dropped += 1
                        m.counters.overflow += 1
                        continue
                    held += batch
            wake = first and bool(self._incoming)
        if wake:
            self._wake()

    def _flush_incoming(self) -> None:
        with self._lock:
            batches, self._incoming = self._incoming, {}
            states, self._incoming_states = self._incoming_states, {}
        for m, batch in batches.items():
            if self._members.get(m.me) is m:
                m.on_team(batch)
        for m, batch in states.items():
            if self._watchers.get(m.me) is m:
                m.on_states(batch)

    def _targets(self, key: str) -> Iterable[Member]:
        """Who hears a team key: an inbox key's recipient, else the members of its subteam."""
        rest = key[len(self._prefix) :].split("/")  # the shapes of Keys.parse_team: 6 parts for an inbox
        if len(rest) == 6 and rest[1] == "to":
            to = self._members.get(rest[2])
            return () if to is None else (to,)
        return self._in.get(rest[0], ())

    # -- from the members (on the loop) -------------------------------------------------------

    def put(
        self,
        member: Member,
        key: str,
        data: bytes,
        *,
        high: bool,
        remote: bool,
        attachment: bytes | None,
        fixed: bool,
        unheard: bool,
        express: bool = False,
    ) -> None:
        """A member's put: team traffic and states reach the other members from here (and zenoh
        carries them to other processes only, or not at all while no one outside listens)."""
        if self._send(member, key, data, attachment, remote):
            remote = True
            if not self.afar(member, key):
                return  # no one outside this process hears it
        pubs = self._publishers.get(member)
        if pubs is None:
            raise ClosedError(f"put on {key} failed: the bus has left its hub")
        pubs.put(
            key, data, high=high, remote=remote, attachment=attachment, fixed=fixed, unheard=unheard, express=express
        )
        member.counters.unheard = pubs.unheard

    def _send(self, member: Member, key: str, data: bytes, attachment: bytes | None, remote: bool) -> bool:
        """A member puts ``data`` under ``key``: True for team traffic and states, which the other
        members (and ``member`` itself unless ``remote``) get from here, so zenoh must carry them to
        other processes only; False for the rest (decision records), left to zenoh."""
        team = bool(self._prefix) and key.startswith(self._prefix)
        state = (
            not team
            and bool(self._state_root)
            and key.startswith(self._state_root)
            and ("/state/" in key or key.endswith("/state"))
        )
        if not (team or state):
            return False
        if not self._outgoing:
            self.loop.call_soon(self._flush_outgoing)
        self._outgoing.append((member, key, data, attachment, remote, team))
        return True

    def _flush_outgoing(self) -> None:
        sent, self._outgoing = self._outgoing, []
        watchers = self._watchers
        states: dict[Member, list[Received]] = {}
        run: Run | None = None  # consecutive messages to all of one instance and type (a round's)
        for sender, key, data, extra, remote, team in sent:
            if not team:
                for m in (*self._state_targets(key), *self._every.values()):
                    if m is not sender or not remote:
                        states.setdefault(m, []).append((key, data, False, extra))
                continue
            item: Received = (key, data, False, extra)
            good = self._decoded(sender, key, data)
            runs = good is not None and not good[0].to and remote and not isinstance(good[1], Inform)
            if good is not None and runs and run is not None and run.joins(sender, good[0], good[1]):
                run.add(sender, *good, item)
                continue
            if run is not None:
                self._hand_run(run)
                run = None
            if good is not None and runs:
                run = Run(sender, *good, item)
                continue
            self._hand(sender, item, self._targets(key), remote, good)
        if run is not None:
            self._hand_run(run)
        for m, batch in states.items():
            self.local += len(batch)
            if watchers.get(m.me) is m:
                m.on_states(batch)

    def _decoded(self, sender: Member, key: str, data: bytes) -> tuple[TeamKey, Message] | None:
        """A member's team message parsed and decoded once for all its recipients; None when it
        is malformed, its sender is not the one its key names, or a codec of the member's own
        raised: each member's own dispatch then counts it, one message at a time."""
        parsed = self.keys.parse_team(key)
        if parsed is None:
            return None
        try:
            msg = sender.codec.decode(data)
        except Exception:  # WireError, or whatever a member's own codec raises
            return None
        return (parsed, msg) if msg.sender == parsed.robot else None

    def _hand_run(self, run: Run) -> None:
        """A run of messages to the members of its subteam: each takes it whole (its own left out)."""
        for m in self._in.get(run.subteam, ()):
            self.local += m.take_run(run)

    def _hand(
        self,
        sender: Member,
        item: Received,
        targets: Iterable[Member],
        remote: bool,
        good: tuple[TeamKey, Message] | None,
    ) -> None:
        """One member's team message (``good``: as :meth:`_decoded` made it) to the members it is
        for, in Python. No round sorting: this runs on the loop, so a round's messages put in one
        turn of it reach their receivers together anyway; each one still strikes its sender off
        its receiver's round (:meth:`Rounds.passed`)."""
        key, data, _, extra = item
        for m in targets:
            if m is sender and remote:
                continue
            self.local += 1
            if good is None or m.codec is not sender.codec or (good[0].to and good[0].to != m.me):
                m.on_team([item])
            else:
                m.take(*good, key, data, extra)


class Run:
    """Consecutive messages that members sent to all, of one decision instance and one type
    (typically a round: every member's vote), each decoded once, handed to every member in one
    call (:meth:`~bite.bus.port.Member.take_run`) instead of one per message and member."""

    __slots__ = (
        "codec",
        "digests",
        "instance",
        "items",
        "keys",
        "msgs",
        "of",
        "pairs",
        "resent",
        "subteam",
        "tag",
        "type",
    )

    def __init__(self, sender: Member, parsed: TeamKey, msg: Message, item: Received) -> None:
        self.instance = msg.instance
        self.subteam = parsed.subteam  # its key's chunk
        self.type = type(msg)
        self.tag = str(self.type.__struct_config__.tag)
        self.codec = sender.codec
        self.of: dict[Member, list[int]] = {}  # the indices of each sender's messages
        self.msgs: list[Message] = []
        self.keys: list[TeamKey] = []  # each message's key, parsed
        self.items: list[Received] = []
        self.pairs: list[tuple[str, str]] = []  # (tag, sender): what the channel has seen
        self.digests: list[int] = []
        self.resent = False
        self.add(sender, parsed, msg, item)

    def joins(self, sender: Member, parsed: TeamKey, msg: Message) -> bool:
        """Whether ``sender``'s ``msg`` continues this run: same instance, subteam, type and codec (a
        member with a codec of its own decodes for itself, with its own cap)."""
        return (
            msg.instance == self.instance
            and parsed.subteam == self.subteam
            and type(msg) is self.type
            and sender.codec is self.codec
        )

    def add(self, sender: Member, parsed: TeamKey, msg: Message, item: Received) -> None:
        self.of.setdefault(sender, []).append(len(self.msgs))
        self.msgs.append(msg)
        self.keys.append(parsed)
        self.items.append(item)
        self.pairs.append((self.tag, msg.sender))
        self.digests.append(hash(item[1]))
        self.resent |= item[3] == RESENT


def _undeclare(*entities: Any) -> None:
    for entity in entities:
        try:
            entity.undeclare()
        except zenoh.ZError as exc:
            _log.warning("undeclare_failed", error=str(exc))
