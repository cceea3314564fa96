"""What a subteam was told before a new member subscribed: asked for once, answered by its members.

Scoping is delivery: a robot subscribes to a subteam's keys when an allocation binds it there.
Its teammates, bound by the same allocation, may reach the subteam's first point and send their
votes a moment before the robot's subscription reached the router; zenoh would deliver those to
no one. So every member of a subteam holds a *queryable* on the subteam's keys (one per
subteam it belongs to, declared with its subscribers), and a robot that joins a subteam asks it,
once, right after subscribing: a query on ``team/<subteam>/**`` (``?from=<robot>``, so that no
one answers its own question). Each member answers from its resend log
(:mod:`bite.bus.resend`) with what it sent to that subteam in the last ``REPLAY_S`` seconds
(never what it sent to another member's inbox), marked as copies sent again, so whatever the
asker already has is dropped as a duplicate and a message of an instance it already closed is
counted late.

Why no message falls between the two: the subscription is declared before the query, on the
same session and link, and zenoh sends declarations ahead of data. A teammate's put that
reaches the router after the subscription is delivered; one put before it is in that
teammate's log when the query reaches it. The bound: a member that joins more than
``REPLAY_S`` seconds after its teammates sent there misses what they sent (their interactions
have timed out by then).

What it costs: both are declared at every allocation that binds a robot to a subteam, so their
callbacks run on zenoh's own thread (:func:`~bite.bus.bridge.direct`: zenoh-python would start a
Python thread for each); a robot on a session of its own does not ask its own queryable (a hub's
members do, for each other); and a member that put nothing under the subteam in the last
``REPLAY_S`` seconds answers without reading its log (:class:`~bite.bus.resend.SentLog` keeps when
it last put under each subteam).
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable, Iterable
from typing import Any

import structlog
import zenoh

from .bridge import direct
from .keyexpr import Keys
from .port import Member

__all__ = ["ASK_TIMEOUT", "REPLAY_S", "Replay"]

_log = structlog.get_logger("bite.bus")

REPLAY_S = 15.0  # seconds of a member's sent messages a new member of its subteam gets again
ASK_TIMEOUT = 5.0  # seconds a question waits for answers (they come on zenoh's thread, never awaited)


class Replay:
    """The queryables of one session's subteams and the questions its members ask (on the loop,
    but for zenoh's callbacks, which hand everything to the loop)."""

    def __init__(
        self,
        loop: asyncio.AbstractEventLoop,
        session: zenoh.Session,
        keys: Keys,
        answerers: Callable[[], Iterable[Member]],
        sink: Callable[[Member], Callable[[zenoh.Sample], None]],
        *,
        here: bool = True,
    ) -> None:
        self.loop = loop
        self.session = session
        self.keys = keys
        self._answerers = answerers  # the members whose logs answer (all of a hub's)
        self._sink = sink  # a member's way to the loop for what it is answered (a relay)
        # whether this session's own queryables are asked too: a hub's other members answer there;
        # a session of one member would only wake its loop to skip its own question
        self._where = zenoh.Locality.ANY if here else zenoh.Locality.REMOTE
        self._closed = False
        self.asked = 0
        self.questions = 0  # questions that reached this session's queryables
        self.answered = 0

    def answer(self, subteam: str) -> Any:
        """A queryable answering questions about ``subteam`` (undeclare it when leaving)."""

        def on_query(query: zenoh.Query) -> None:  # on zenoh's thread
            self.questions += 1
            try:
                self.loop.call_soon_threadsafe(self._answer, query)
            except RuntimeError:  # the loop is closed
                query.drop()  # type: ignore[no-untyped-call]

        return self.session.declare_queryable(self.keys.scope_all(subteam), direct(on_query), complete=False)

    def _answer(self, query: zenoh.Query) -> None:
        try:
            if self._closed:
                return
            asker = query.parameters.get("from")
            expr = str(query.key_expr)
            for m in self._answerers():
                if m.me == asker:
                    continue
                copies = m.replay(expr)
                for key, data, attachment in copies:
                    query.reply(key, data, attachment=attachment)
                m.counters.replies += len(copies)
                self.answered += len(copies)
        except zenoh.ZError as exc:
            _log.debug("replay_answer_failed", error=str(exc))
        finally:
            query.drop()  # type: ignore[no-untyped-call]

    def ask(self, member: Member, subteam: str) -> None:
        """``member`` just subscribed to ``subteam``: ask its teammates for what they sent there."""
        sink = self._sink(member)
        counters = member.counters

        def on_reply(reply: zenoh.Reply) -> None:  # on zenoh's thread
            sample = reply.ok
            if sample is not None:
                counters.replayed += 1
                sink(sample)

        self.asked += 1
        try:
            self.session.get(
                f"{self.keys.scope_all(subteam)}?from={member.me}",
                direct(on_reply),
                consolidation=zenoh.ConsolidationMode.NONE,
                timeout=ASK_TIMEOUT,
                allowed_destination=self._where,
            )
        except zenoh.ZError as exc:  # the session is closing: nothing to catch up on
            _log.debug("replay_ask_failed", subteam=subteam, error=str(exc))

    def close(self) -> None:
        """Answer nothing more."""
        self._closed = True
