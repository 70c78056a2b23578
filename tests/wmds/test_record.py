"""Record and Entry (wmds.core.record): supersession, rank, winner, conflict, context."""

from __future__ import annotations

import dataclasses
import itertools

import pytest
from hypothesis import given

from tests.wmds.strategies import TOPIC, histories, maximal
from wmds.core.dot import Dot
from wmds.core.record import Entry, Record
from wmds.core.vclock import VersionVector


def rec(node: str, counter: int, context: dict | None = None, value=None, key="/k") -> Record:
    value = {"by": node} if value is None else value
    return Record(TOPIC, key, value, Dot(node, counter), VersionVector(context or {}))


def tomb(node: str, counter: int, context: dict | None = None) -> Record:
    return Record(TOPIC, "/k", None, Dot(node, counter), VersionVector(context or {}))


def test_record_basics():
    r = rec("a", 1)
    assert not r.tombstone and tomb("a", 2, {"a": 1}).tombstone
    assert r.rank == (1, "a", 1)
    with pytest.raises(dataclasses.FrozenInstanceError):
        r.value = {}  # type: ignore[misc]


def test_supersedes_examples():
    a1 = rec("a", 1)
    b1 = rec("b", 1, {"a": 1})
    c1 = rec("c", 1)
    assert b1.supersedes(a1) and not a1.supersedes(b1)
    assert not c1.supersedes(a1) and not a1.supersedes(c1)  # concurrent
    assert not a1.supersedes(a1)  # own context never covers own dot


def test_rank_examples():
    a1 = rec("a", 1)
    b1 = rec("b", 1)
    a2 = rec("a", 2, {"a": 1, "b": 1})
    assert a1.rank < b1.rank  # concurrent, same history size: the dot breaks the tie
    assert a2.rank == (3, "a", 2)
    assert a2.rank > b1.rank > a1.rank
    # An origin's own earlier counters in the context are not counted twice.
    assert rec("a", 5, {"a": 4}).rank == (5, "a", 5)


def test_entry_single_version():
    r = rec("a", 1, value={"x": 1})
    entry = Entry(TOPIC, "/k", (r,))
    assert entry.winner is r and entry.value == {"x": 1}
    assert entry.siblings == (r,) and not entry.conflict and not entry.deleted
    assert entry.context == VersionVector({"a": 1})


def test_entry_conflict_and_deleted():
    a = rec("a", 2, {"a": 1})
    b = tomb("b", 1, {"a": 1})
    entry = Entry(TOPIC, "/k", (a, b))
    assert entry.conflict and not entry.deleted and entry.value == a.value
    assert entry.context == VersionVector({"a": 2, "b": 1})
    gone = Entry(TOPIC, "/k", (tomb("a", 3, {"a": 2}), b))
    assert gone.deleted and gone.value is None and gone.conflict


# -- properties over causally consistent histories -----------------------------------------


@given(histories(max_writes=12))
def test_rank_grows_strictly_along_supersession(versions):
    for old, new in itertools.permutations(versions, 2):
        if new.supersedes(old):
            assert new.rank > old.rank
            assert new.context.dominates(old.context)


@given(histories(max_writes=12))
def test_supersession_is_a_strict_partial_order(versions):
    for x in versions:
        assert not x.supersedes(x)
    for x, y in itertools.permutations(versions, 2):
        assert not (x.supersedes(y) and y.supersedes(x))
    for x, y, z in itertools.permutations(versions, 3):
        if x.supersedes(y) and y.supersedes(z):
            assert x.supersedes(z)


@given(histories(max_writes=12))
def test_rank_is_a_total_order_on_distinct_versions(versions):
    ranks = [v.rank for v in versions]
    assert len(set(ranks)) == len(ranks)


@given(histories(max_writes=12))
def test_a_write_supersedes_what_its_writer_held(versions):
    """Each version's context covers its own origin's earlier writes (one key)."""
    for old, new in itertools.permutations(versions, 2):
        if old.dot.node == new.dot.node and old.dot.counter < new.dot.counter:
            assert new.supersedes(old)


def _entry(versions: list[Record]) -> Entry:
    kept = [v for v in versions if v.dot in maximal(versions)]
    kept.sort(key=lambda v: v.rank, reverse=True)
    return Entry(TOPIC, "/k", tuple(kept))


@given(histories(max_writes=12))
def test_entry_of_the_maximal_versions(versions):
    entry = _entry(versions)
    assert entry.winner.rank == max(v.rank for v in entry.versions)
    assert entry.value == entry.winner.value
    assert entry.conflict == (len(entry.versions) > 1)
    assert entry.deleted == all(v.value is None for v in entry.versions)
    for version in entry.versions:
        assert entry.context.covers(version.dot)
        assert entry.context.dominates(version.context)
    # A write carrying the entry's context supersedes every version ever written.
    resolving = Record(TOPIC, "/k", {}, Dot("z", 1), entry.context)
    assert all(resolving.supersedes(v) for v in versions)


@given(histories(max_writes=12))
def test_the_winner_is_the_highest_ranked_version_overall(versions):
    """The highest-ranked version is never superseded, so it always survives as winner."""
    best = max(versions, key=lambda v: v.rank)
    assert best.dot in maximal(versions)
    assert _entry(versions).winner == best
