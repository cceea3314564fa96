"""A whole team on this machine, and what is made of its run.

- :mod:`~bite.team.runner`: :func:`run_team` (an embedded router, one agent per robot, in this
  process or as ``bite-agent`` processes) and :class:`TeamReport`;
- :mod:`~bite.team.display`: the live lines and the summary of ``bite run``;
- :mod:`~bite.team.plot`: the picture of the robots' paths;
- :mod:`~bite.team.outputs`: the run's output files, checked before the work starts, and its
  ``--json`` summary;
- :mod:`~bite.team.experiment`: the paper's experiment (``bite experiment``).
"""

from .runner import TeamReport, agent_command, run_team, team_config

__all__ = ["TeamReport", "agent_command", "run_team", "team_config"]
