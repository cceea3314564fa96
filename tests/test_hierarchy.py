"""The organization hierarchy: implicit subteams, the DAG, and behavior links both ways."""

from __future__ import annotations

import pytest

from bite.kernel import WHOLE_TEAM, TeamHierarchy, allocate_by_ids

from kernel_helpers import B


def test_whole_team_and_singletons_exist() -> None:
    """The whole team and every singleton exist without being declared."""
    h = TeamHierarchy(["a", "b", "c"], {"pair": ["a", "b"]})
    assert h.members(WHOLE_TEAM) == {"a", "b", "c"}
    assert h.members("b") == {"b"}
    assert h.members("pair") == {"a", "b"}
    with pytest.raises(KeyError):
        h.members("nobody")


def test_dag_edges_are_direct_subsets() -> None:
    """An edge R1 -> R2 means R2 is a subset of R1 with nothing declared between them."""
    h = TeamHierarchy(["a", "b", "c"], {"pair": ["a", "b"]})
    assert h.parents("a") == ["pair"]
    assert h.parents("c") == [WHOLE_TEAM]
    assert h.parents("pair") == [WHOLE_TEAM]
    assert sorted(h.children(WHOLE_TEAM)) == ["c", "pair"]
    assert sorted(h.subteams_of("a")) == ["a", "pair", WHOLE_TEAM]


def test_links_both_ways_and_relinking() -> None:
    """link() records behavior -> subteam and subteam -> behaviors; relinking moves it."""
    h = TeamHierarchy(["a", "b"])
    h.link("walk", WHOLE_TEAM)
    h.link("lead", "a")
    assert h.team_of("walk") == WHOLE_TEAM and h.behaviors_of("a") == {"lead"}
    h.link("lead", "b")
    assert h.behaviors_of("a") == set() and h.who("lead") == {"b"}


def test_allocation_creates_subteams_named_by_members() -> None:
    """A group with no declared subteam gets one named after its members; declared ones are reused."""
    h = TeamHierarchy(["a", "b", "c"], {"pair": ["a", "b"]})
    assert h.name_for({"a", "b"}) == "pair"
    assert h.name_for({"b", "c"}) == "b+c"
    assert h.members("b+c") == {"b", "c"}


def test_allocate_by_ids_respects_order_and_quotas() -> None:
    """SF2's rule: ids take children in order, one each, then round-robin where there is room."""
    kids = [B("caller", members=1), B("voter")]
    assert allocate_by_ids({"c", "a", "b"}, kids) == {"a": "caller", "b": "voter", "c": "voter"}
    three = [B("l"), B("f1"), B("f2")]
    assert allocate_by_ids({"a", "b"}, three) == {"a": "l", "b": "f1"}
    assert allocate_by_ids({"a", "b", "c", "d"}, three) == {"a": "l", "b": "f1", "c": "f2", "d": "l"}
