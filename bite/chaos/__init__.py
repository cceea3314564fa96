"""``bite chaos``: run a team under injected faults, record its history, check its invariants.

Jepsen's method on one machine: a nemesis (:mod:`.nemesis`) injects one seeded fault per run into
a team of ``bite-agent`` processes behind their own router (:mod:`.procs`) and link proxies
(:mod:`.proxy`, :mod:`.links`), a forger (:mod:`.forge`) plays the stranger on the network, a
tap records the history (:mod:`.history`), and the checker (:mod:`.checker`) judges it against
each protocol's stated guarantee. :mod:`.runner` ties them together; :mod:`.report` makes the
table.
"""

from .checker import AGREES_UNDER, INVARIANTS, Violation, check
from .history import History
from .linkprofile import PROFILES, LinkProfile, link_profile
from .nemesis import FAULTS, QUICK, FaultPlan, plan
from .proxy import LinkProxy
from .report import ChaosResult, RunResult, replay_command, run_lines, write_result
from .runner import run_cap, run_chaos, run_once

__all__ = [
    "AGREES_UNDER",
    "FAULTS",
    "INVARIANTS",
    "PROFILES",
    "QUICK",
    "ChaosResult",
    "FaultPlan",
    "History",
    "LinkProfile",
    "LinkProxy",
    "RunResult",
    "Violation",
    "check",
    "link_profile",
    "plan",
    "replay_command",
    "run_cap",
    "run_chaos",
    "run_lines",
    "run_once",
    "write_result",
]
