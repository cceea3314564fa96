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
    """Subteams by name with their members; behavior ↔ subteam links.

    The singletons are implicit until something enumerates the subteams (an interaction's own
    hierarchy is made per decision instance; most never list them), so making one costs the same
    for 50 robots as for 3.
    """

    def __init__(self, robots: Iterable[str], subteams: Mapping[str, Iterable[str]] = {}) -> None:
        self.robots: tuple[str, ...] = tuple(robots)
        self._whole = frozenset(self.robots)
        self._declared: dict[str, frozenset[str]] = {name: frozenset(m) for name, m in subteams.items()}
        self._all: dict[str, frozenset[str]] | None = None  # every subteam, singletons too (when first needed)
        self._by_group: dict[frozenset[str], str] = {}  # members -> the first subteam that has exactly them
        self._behavior_team: dict[str, str] = {}
        self._team_behaviors: dict[str, set[str]] = {}

    def _subteams(self) -> dict[str, frozenset[str]]:
        """Every subteam by name: the whole team, each singleton, the declared and created ones."""
        if self._all is None:
            every = {WHOLE_TEAM: self._whole}
            every.update({r: frozenset((r,)) for r in self.robots})
            every.update(self._declared)
            self._all = every
            for name, m in every.items():
                self._by_group.setdefault(m, name)
        return self._all

    def members(self, subteam: str) -> frozenset[str]:
        """The robots of ``subteam`` (KeyError if unknown)."""
        if self._all is not None:
            return self._all[subteam]
        m = self._declared.get(subteam)
        if m is not None:
            return m
        if subteam == WHOLE_TEAM:
            return self._whole
        if subteam in self._whole:
            return frozenset((subteam,))
        raise KeyError(subteam)

    def names(self) -> list[str]:
        """Every subteam's name, the whole team first."""
        return list(self._subteams())

    def name_for(self, members: Iterable[str]) -> str:
        """The subteam with exactly these members, created if it does not exist yet."""
        every = self._subteams()
        group = frozenset(members)
        name = self._by_group.get(group)
        if name is not None:
            return name
        name = "+".join(sorted(group))
        every[name] = group
        self._by_group[group] = name
        return name

    def parents(self, subteam: str) -> list[str]:
        """Immediate supersets of ``subteam`` (its parents in the DAG)."""
        every = self._subteams()
        mine = every[subteam]
        supers = [n for n, m in every.items() if mine < m]
        return [n for n in supers if not any(mine < every[o] < every[n] for o in supers)]

    def children(self, subteam: str) -> list[str]:
        """Immediate subsets of ``subteam`` (its children in the DAG)."""
        return [n for n in self._subteams() if subteam in self.parents(n)]

    def subteams_of(self, robot: str) -> list[str]:
        """Every subteam ``robot`` belongs to."""
        return [n for n, m in self._subteams().items() if robot in m]

    def link(self, behavior: str, subteam: str) -> None:
        """Record that ``subteam`` jointly executes ``behavior`` (both directions)."""
        old = self._behavior_team.get(behavior)
        if old == subteam:
            return  # linked already (a behavior run again by the same subteam)
        if old is not None:
            was = self._team_behaviors.get(old)
            if was is not None:
                was.discard(behavior)
        self._behavior_team[behavior] = subteam
        team = self._team_behaviors.get(subteam)
        if team is None:
            team = self._team_behaviors[subteam] = set()
        team.add(behavior)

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
        return self.members(team) if team else frozenset()
