"""The organization hierarchy: a DAG of subteams, and the links between subteams and behaviors.

The whole team (named ``team``) and every singleton (named by the robot's id) always exist;
declared subteams sit between them. An edge ⟨R1, R2⟩ means R2 ⊂ R1 with nothing declared in
between. Allocation adds subteams at run time (named after their members, ``a+b``, unless a
declared subteam has exactly those members) and links behaviors to them both ways.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping

__all__ = ["WHOLE_TEAM", "TeamHierarchy"]

WHOLE_TEAM = "team"


class TeamHierarchy:
    """Subteams by name with their members; behavior ↔ subteam links."""

    def __init__(self, robots: Iterable[str], subteams: Mapping[str, Iterable[str]] = {}) -> None:
        self.robots: tuple[str, ...] = tuple(robots)
        self._members: dict[str, frozenset[str]] = {WHOLE_TEAM: frozenset(self.robots)}
        self._members.update({r: frozenset((r,)) for r in self.robots})
        for name, members in subteams.items():
            self._members[name] = frozenset(members)
        self._by_group: dict[frozenset[str], str] = {}  # members -> the first subteam that has exactly them
        for name, m in self._members.items():
            self._by_group.setdefault(m, name)
        self._behavior_team: dict[str, str] = {}
        self._team_behaviors: dict[str, set[str]] = {}

    def members(self, subteam: str) -> frozenset[str]:
        """The robots of ``subteam`` (KeyError if unknown)."""
        return self._members[subteam]

    def names(self) -> list[str]:
        """Every subteam's name, the whole team first."""
        return list(self._members)

    def name_for(self, members: Iterable[str]) -> str:
        """The subteam with exactly these members, created if it does not exist yet."""
        group = frozenset(members)
        name = self._by_group.get(group)
        if name is not None:
            return name
        name = "+".join(sorted(group))
        self._members[name] = group
        self._by_group[group] = name
        return name

    def parents(self, subteam: str) -> list[str]:
        """Immediate supersets of ``subteam`` (its parents in the DAG)."""
        mine = self._members[subteam]
        supers = [n for n, m in self._members.items() if mine < m]
        return [n for n in supers if not any(mine < self._members[o] < self._members[n] for o in supers)]

    def children(self, subteam: str) -> list[str]:
        """Immediate subsets of ``subteam`` (its children in the DAG)."""
        return [n for n in self._members if subteam in self.parents(n)]

    def subteams_of(self, robot: str) -> list[str]:
        """Every subteam ``robot`` belongs to."""
        return [n for n, m in self._members.items() if robot in m]

    def link(self, behavior: str, subteam: str) -> None:
        """Record that ``subteam`` jointly executes ``behavior`` (both directions)."""
        old = self._behavior_team.get(behavior)
        if old is not None:
            self._team_behaviors.get(old, set()).discard(behavior)
        self._behavior_team[behavior] = subteam
        self._team_behaviors.setdefault(subteam, set()).add(behavior)

    def team_of(self, behavior: str) -> str | None:
        """The subteam linked to ``behavior``, if it is known."""
        return self._behavior_team.get(behavior)

    def behaviors_of(self, subteam: str) -> set[str]:
        """The behaviors ``subteam`` is linked to."""
        return set(self._team_behaviors.get(subteam, ()))

    def links(self) -> list[tuple[str, str]]:
        """Every (subteam, behavior) link, as allocation left them."""
        return [(t, b) for b, t in self._behavior_team.items()]

    def who(self, behavior: str) -> frozenset[str]:
        """The robots linked to ``behavior`` (empty if nobody is)."""
        team = self._behavior_team.get(behavior)
        return self._members[team] if team else frozenset()
