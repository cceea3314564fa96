"""One robot's agent: its configuration, its assembly, its lifecycle, what it publishes and how it
watches its team.

- :mod:`~bite.agent.config`: :class:`AgentConfig` (everything an agent needs besides the spec,
  validated once) and :class:`AgentReport` (how its mission ended);
- :mod:`~bite.agent.assembly`: :func:`open_agent`, the one place an agent is built;
- :mod:`~bite.agent.lifecycle`: :class:`Agent` (join, mission, shutdown);
- :mod:`~bite.agent.telemetry`: the state, decisions and stats it publishes;
- :mod:`~bite.agent.teamwatch`: what it does when a teammate, the router or itself is lost.
"""

from .assembly import driver_choice, freeze_startup, open_agent
from .config import AgentConfig, AgentReport, BusSettings, agent_config, read_report, write_report
from .lifecycle import Agent

__all__ = [
    "Agent",
    "AgentConfig",
    "AgentReport",
    "BusSettings",
    "agent_config",
    "driver_choice",
    "freeze_startup",
    "open_agent",
    "read_report",
    "write_report",
]
