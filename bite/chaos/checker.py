"""The checker: a run's history against the invariants each protocol states.

Four invariants, checked offline over a :class:`~bite.chaos.history.History`:

- **agreement**: members that commit one decision instance commit the same result. A divergence
  is a violation when the protocol's documented guarantee (docs/interactions.md) includes
  agreement under the run's fault (:data:`AGREES_UNDER`; under ``forge`` on a plain router only
  the protocols that take no result from others, :func:`claimed`: a forged valid result is the
  caller's, byte for byte); otherwise it is still a violation when
  the team reported the run as a success (a split must be reported, whatever the protocol), and
  is listed as ``unclaimed`` in the run's notes. One robot id committing two different results
  for one instance (a duplicate id that ran) is a violation.
- **validity**: a decide result is one of the point's candidates (its ``next``); an allocation
  names only the point's children, each robot once, respects ``members`` caps and leaves no child
  unstaffed while another child has more than one robot; a terminate result is ``-`` or a
  behavior; no committed result is empty (what a fallback chose must be recorded).
- **termination**: every instance ends within its protocol's timeout + lease + grace; every
  agent process ends by the run's cap (a hang otherwise), either done or failed with an error;
  under a fault the team is meant to ride through (:data:`RIDE_THROUGH`: a pause shorter than
  the lease, delay, loss, a router outage shorter than ``settings.router_outage``, 10 s by
  default) every agent ends done; a member resumed after a pause longer than the lease does not
  blame a teammate for its own absence; a robot a teammate's state lists as dropped never ends
  done (it must stop, naming itself).
- **integrity**: no agent crashes (exit code 0, 1 or 2, no traceback, unless the nemesis killed
  it); under ``duplicate``, exactly one agent per robot id runs the mission and the other exits 2.
  Under ``forge`` and ``flood`` it depends on the mode (:func:`_forgery`):

  - *lab mode* (mutual TLS + ACL): forged input changes nothing. Every agent ends done, no
    forged message reaches the team (the witness saw none of them: the router denied them all),
    no liveliness token of an id outside the team appears.
  - *plain router*: nothing authenticates a sender, so a forged but valid-looking message under
    a robot's key (an inform, a ``done``) cannot be told from a real one and may strand that
    robot or its teammates. What is promised: no agent crashes; every agent ends, done or failed
    with an error from its own report, within ``settings.mission_timeout`` (an agent still
    running at the run's cap is *stranded*, noted, and a termination violation only when the cap
    was at least that bound); every malformed or oversized payload that reached the team is
    refused and counted (at least one refusal counted when the witness saw one arrive). A
    ``flood`` on a plain router carries no valid-looking decision: every agent must end done.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

from ..bus.messages import DecisionRecord
from ..spec import Team
from .history import History

__all__ = ["AGREES_UNDER", "INVARIANTS", "RIDE_THROUGH", "Violation", "check", "claimed", "fault_class"]

INVARIANTS = ("agreement", "validity", "termination", "integrity", "switch")  # switch: bite.chaos.interrupts

_CRASH_SAFE = {"SF1", "SF4", "SF7", "SF9", "S1", "S2", "S3"}  # agreement claimed under a crash
_SILENT = {"SF1", "SF2", "SF7"}  # decide or allocate from what each robot knows, taking no result from others
_ALL = {"SF1", "SF2", "SF3", "SF4", "SF5", "SF6", "SF7", "SF8", "SF9", "S1", "S2", "S3"}

AGREES_UNDER: dict[str, set[str]] = {
    "none": _ALL,
    "kill": _CRASH_SAFE,  # SF2's views may split for one lease; SF3/5/6/8 promise only termination
    "pause-short": _ALL,  # a pause shorter than the lease is only a slow member
    "pause-long": _CRASH_SAFE,  # crash-recover: the resumed member must learn it was dropped
    "partition": set(),  # no protocol keeps a quorum: both sides progress
    "site-cut": set(),  # a partition between sites: both sides progress
    "delay": _ALL,
    "loss": _ALL,
    "router-restart": _ALL,  # an outage within settings.router_outage is to be ridden through
    "forge": _ALL,  # in lab mode; on a plain router only the silent ones (see claimed)
    "flood": _ALL,
    "duplicate": _ALL,
}

RIDE_THROUGH = ("pause-short", "delay", "loss", "router-restart")
ROUTER_OUTAGE_S = 10.0  # the stated default for settings.router_outage


@dataclass(frozen=True)
class Violation:
    """One broken invariant in one run."""

    invariant: str
    detail: str


def fault_class(history: History) -> str:
    """The fault as the guarantee table names it (``pause`` splits by its length vs the lease)."""
    if history.fault != "pause":
        return history.fault
    for n in history.noted("plan"):
        return "pause-long" if n.detail.get("vs_lease") == "longer" else "pause-short"
    return "pause-long"


def _protocol(record: DecisionRecord) -> str:
    return record.protocol.split(":")[0].split("(")[0].strip().upper()


def check(history: History, team: Team, lease_s: float, grace_s: float = 2.0) -> list[Violation]:
    """Every violation in ``history``; notes on unclaimed divergences go into ``history.notes``."""
    out: list[Violation] = []
    out += _agreement(history)
    out += _validity(history, team)
    out += _termination(history, team, lease_s, grace_s)
    out += _integrity(history)
    from .interrupts import check_switches  # it imports this module's Violation

    out += check_switches(history, team)
    return out


def _team_succeeded(history: History) -> bool:
    return bool(history.ends) and all(e.status == "done" for e in history.ends if not e.process.endswith("#dup"))


def claimed(history: History) -> set[str]:
    """The protocols that promise agreement under this run's fault (and mode)."""
    if history.fault == "forge" and not history.lab:
        return set(_SILENT)  # a forged valid result is, byte for byte, the real one: taken as such
    return AGREES_UNDER.get(fault_class(history), set())


def _agreement(history: History) -> list[Violation]:
    out = []
    claimed_under = claimed(history)
    when = dict(zip((id(d) for d in history.decisions), history.decision_times, strict=False))
    for instance, records in history.by_instance().items():
        per_robot: dict[str, set[str]] = {}
        for r in records:
            per_robot.setdefault(r.sender, set()).add(r.result)
        for robot, results in per_robot.items():
            if len(results) > 1:
                out.append(Violation("agreement", f"{instance}: robot {robot} committed {sorted(results)}"))
        results = {res for rs in per_robot.values() for res in rs}
        if len(results) <= 1:
            continue
        protocol = _protocol(records[0])
        who = "; ".join(f"{rb}: {'|'.join(sorted(rs))}" for rb, rs in sorted(per_robot.items()))
        if protocol in claimed_under:
            out.append(Violation("agreement", f"{instance} ({protocol}) split: {who}"))
        elif _team_succeeded(history):
            out.append(Violation("agreement", f"{instance} ({protocol}) split reported as success: {who}"))
        else:
            t = max((when.get(id(r), 0.0) for r in records), default=0.0)  # when the split was complete
            history.note(t, "unclaimed_split", instance=instance, protocol=protocol, results=who)
    return out


def _validity(history: History, team: Team) -> list[Violation]:
    out = []
    behaviors = team.graph.behaviors
    for r in history.decisions:
        b = behaviors.get(r.point)
        where = f"{r.instance} by {r.sender} ({r.protocol}, {r.outcome})"
        if b is None:
            out.append(Violation("validity", f"{where}: point {r.point!r} is not a behavior"))
            continue
        if not r.result:
            out.append(Violation("validity", f"{where}: no result recorded"))
            continue
        if r.kind == "decide" and r.result not in b.next:
            out.append(Violation("validity", f"{where}: {r.result!r} is not a candidate of {r.point}"))
        elif r.kind == "allocate":
            out += [Violation("validity", f"{where}: {p}") for p in _allocation_problems(r, team)]
        elif r.kind == "terminate" and r.result != "-" and r.result not in behaviors:
            out.append(Violation("validity", f"{where}: {r.result!r} is not a behavior"))
    return out


def _allocation_problems(r: DecisionRecord, team: Team) -> Iterable[str]:
    behaviors = team.graph.behaviors
    children = behaviors[r.point].children
    staff: dict[str, list[str]] = {c: [] for c in children}
    seen: set[str] = set()
    for pair in r.result.split(","):
        robot, _, child = pair.partition("=")
        if robot in seen:
            yield f"robot {robot} allocated twice"
        seen.add(robot)
        if child not in staff:
            yield f"{child!r} is not a child of {r.point}"
            continue
        staff[child].append(robot)
    if r.members and not seen <= set(r.members):
        yield f"allocates non-members {sorted(seen - set(r.members))}"
    for child, robots in staff.items():
        cap = behaviors[child].members
        if cap is not None and len(robots) > cap:
            yield f"{child} has {len(robots)} robots, its cap is {cap}"
    crowded = [c for c, rs in staff.items() if len(rs) > 1]
    empty = [c for c, rs in staff.items() if not rs]
    if crowded and empty:
        yield f"{', '.join(empty)} unstaffed while {', '.join(crowded)} has more than one robot"


def _termination(history: History, team: Team, lease_s: float, grace_s: float) -> list[Violation]:
    out = []
    for r in history.decisions:
        try:
            timeout = team.library(r.protocol).timeout
        except Exception:  # an unknown protocol name in a record: bound it by the default
            timeout = 5.0
        bound = timeout + lease_s + grace_s
        if r.ms > bound * 1e3:
            out.append(Violation("termination", f"{r.instance} by {r.sender}: {r.ms / 1e3:.1f} s > {bound:.1f} s"))
    killed = _killed(history)
    fault = fault_class(history)
    outage = float(getattr(team.spec.settings, "router_outage", ROUTER_OUTAGE_S))
    if fault in RIDE_THROUGH:
        healed = [n.t for n in history.noted("fault_end")]
        began = [n.t for n in history.noted("fault_start")]
        lasted = healed[0] - began[0] if healed and began else 0.0
        if fault != "router-restart" or lasted < outage:
            for e in history.ends:
                if not e.hung and e.status != "done":
                    out.append(
                        Violation(
                            "termination", f"{fault} ({lasted:.1f} s): {e.process} ended {e.status}: {e.error[:160]}"
                        )
                    )
    if fault == "pause-long":
        paused = {str(n.detail.get("process")) for n in history.noted("paused")}
        for e in history.ends:
            if e.process in paused and "was lost" in e.error and f"'{e.robot}'" not in e.error:
                out.append(
                    Violation("termination", f"{e.process} resumed after being dropped and blames: {e.error[:160]}")
                )
    out += _dropped_but_done(history)
    stranded = _stranded_allowed(history, team, lease_s, grace_s)
    capped = [n.t for n in history.noted("cap_reached")]
    for e in history.ends:
        if e.hung and stranded:
            t = capped[0] if capped else 0.0
            history.note(t, "stranded", process=e.process, bound_s=team.spec.settings.mission_timeout)
        elif e.hung:
            out.append(Violation("termination", f"{e.process} still running at the run's cap (killed)"))
        elif e.process not in killed and e.status == "failed" and not e.error:
            out.append(Violation("termination", f"{e.process} failed without an error message"))
    return out


def _dropped_but_done(history: History) -> list[Violation]:
    """A robot a teammate dropped must stop (naming itself), never end done: it went on alone."""
    dropped_by: dict[str, list[str]] = {}
    for sender, state in sorted(history.finals.items()):
        for robot in state.dropped:
            if robot != sender:
                dropped_by.setdefault(robot, []).append(sender)
    return [
        Violation("termination", f"{e.process} ended done though {', '.join(dropped_by[e.robot])} dropped it")
        for e in history.ends
        if e.robot in dropped_by and e.status == "done" and not e.process.endswith("#dup")
    ]


def _stranded_allowed(history: History, team: Team, lease_s: float, grace_s: float) -> bool:
    """A plain-router forge run whose cap came before the mission's own bound (see the module doc)."""
    if history.fault != "forge" or history.lab:
        return False
    caps = [float(n.detail.get("cap_s", 0.0)) for n in history.noted("cap_reached")]
    return bool(caps) and caps[0] < team.spec.settings.mission_timeout + lease_s + grace_s


def _killed(history: History) -> set[str]:
    return {str(n.detail.get("process")) for n in history.noted("killed")}


def _integrity(history: History) -> list[Violation]:
    out = []
    killed = _killed(history)
    for e in history.ends:
        if e.process in killed or e.hung:
            continue
        if e.traceback:
            out.append(Violation("integrity", f"{e.process} crashed: {e.traceback.strip().splitlines()[-1]}"))
        elif e.exit_code not in (0, 1, 2):
            out.append(Violation("integrity", f"{e.process} exited with code {e.exit_code}"))
    fault = history.fault
    if fault in ("forge", "flood"):
        out += _forgery(history)
    if fault == "duplicate":
        robot = next((e.robot for e in history.ends if e.process.endswith("#dup")), None)
        pair = [e for e in history.ends if e.robot == robot]
        dup = next((e for e in pair if e.process.endswith("#dup")), None)
        if dup is not None and "did not join" in dup.error:  # it came after the team had finished
            why = f"the duplicate of {robot} started after its team had left (it found no teammate)"
            history.note(dup.ended, "fault_not_applied", fault=fault, why=why)
            return out
        desc = ", ".join(f"{e.process}: exit {e.exit_code} {e.status}" for e in pair)
        ran = [e for e in pair if e.status == "done"]
        refused = [e for e in pair if e.status != "done" and ("already running" in e.error or e.exit_code == 2)]
        if len(ran) > 1:
            out.append(Violation("integrity", f"duplicate id {robot}: both agents ran the mission ({desc})"))
        elif not refused:
            out.append(Violation("integrity", f"duplicate id {robot} not refused ({desc})"))
        elif any(e.exit_code != 2 for e in refused):
            code = refused[0].exit_code
            out.append(Violation("integrity", f"duplicate id {robot} refused with exit {code}, not 2 ({desc})"))
    return out


MALFORMED = ("garbage", "truncated", "oversized")  # forged classes an agent's codec must refuse


def _forgery(history: History) -> list[Violation]:
    """Integrity under ``forge`` and ``flood``, by mode (see the module doc)."""
    out = []
    fault, mode = history.fault, "lab" if history.lab else "plain"
    for e in history.ends:
        if e.status == "done" or (e.hung and not history.lab and fault == "forge"):
            continue  # a stranded agent is judged by termination
        if history.lab or fault == "flood":
            out.append(Violation("integrity", f"{fault} ({mode}): {e.process} ended {e.status}: {e.error[:160]}"))
        elif e.status != "failed" or not e.error or "no report" in e.error:
            out.append(Violation("integrity", f"{fault} ({mode}): {e.process} ended {e.status} without a cause"))
    if history.lab:
        for what, n in sorted(history.reached.items()):
            if n:
                out.append(Violation("integrity", f"{fault} (lab): {n} forged {what} message(s) got past the ACL"))
        for robot in history.strangers_joined():
            out.append(
                Violation("integrity", f"{fault} (lab): a forged liveliness token for {robot!r} got past the ACL")
            )
    else:
        arrived = sum(n for what, n in history.reached.items() if what.rpartition(":")[2] in MALFORMED)
        counted = sum(e.rejected.get(k, 0) for e in history.ends for k in ("malformed", "oversized"))
        if arrived and not counted:
            out.append(Violation("integrity", f"{fault} (plain): {arrived} malformed payload(s) arrived, none refused"))
    return out
