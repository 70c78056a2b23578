"""VersionVector (wmds.core.vclock) and Dot: compare, merge and their lattice laws."""

from __future__ import annotations

import pytest
from hypothesis import given

from tests.wmds.strategies import SMALL_NODES, dot_sets, dots, version_vectors
from wmds.core.dot import Dot
from wmds.core.knowledge import Knowledge
from wmds.core.vclock import EMPTY, Ordering, VersionVector


def vv(**entries: int) -> VersionVector:
    return VersionVector(entries)


def test_dot_is_a_comparable_tuple():
    dot = Dot("a", 3)
    assert str(dot) == "a:3"
    assert dot == ("a", 3)
    assert Dot("a", 3) < Dot("a", 10) < Dot("b", 1)
    assert {Dot("a", 1): 1}[Dot("a", 1)] == 1


def test_mapping_behaviour():
    v = vv(a=2, b=0, c=5)
    assert dict(v) == {"a": 2, "c": 5}  # zero counters are dropped
    assert len(v) == 2
    assert v["a"] == 2
    assert v.get("b") == 0 and v.get("zz") == 0 and v.get("zz", 7) == 7
    assert "a" in v and "b" not in v
    with pytest.raises(KeyError):
        v["b"]
    assert v == vv(c=5, a=2) and hash(v) == hash(vv(c=5, a=2))
    assert v != vv(a=2)
    assert v != {"a": 2, "c": 5}  # only vectors compare equal to vectors
    assert repr(v) == "VersionVector({a:2, c:5})"
    assert EMPTY == VersionVector() == vv(a=0) and len(EMPTY) == 0


def test_compare_examples():
    assert vv(a=1).compare(vv(a=1)) is Ordering.EQUAL
    assert vv(a=1).compare(vv(a=2)) is Ordering.BEFORE
    assert vv(a=2, b=1).compare(vv(a=2)) is Ordering.AFTER
    assert vv(a=1).compare(vv(b=1)) is Ordering.CONCURRENT
    assert EMPTY.compare(vv(a=1)) is Ordering.BEFORE
    assert EMPTY.compare(EMPTY) is Ordering.EQUAL


def test_covers_and_with_dot_examples():
    v = vv(a=3)
    assert v.covers(Dot("a", 1)) and v.covers(Dot("a", 3))
    assert not v.covers(Dot("a", 4)) and not v.covers(Dot("b", 1))
    assert v.with_dot(Dot("a", 2)) is v  # already covered: unchanged
    assert v.with_dot(Dot("a", 4)) == vv(a=4)  # next to the counter: it moves up
    assert v.with_dot(Dot("b", 1)) == vv(a=3, b=1)
    # Beyond a gap the dot stays apart: a:4 (perhaps an unseen sibling) is not covered.
    beyond = v.with_dot(Dot("a", 5))
    assert beyond.covers(Dot("a", 5)) and not beyond.covers(Dot("a", 4))
    assert beyond.dots == {Dot("a", 5)} and dict(beyond) == {"a": 3}
    assert beyond.max_counter("a") == 5 and beyond.total() == 4
    assert repr(beyond) == "VersionVector({a:3} +a:5)"
    assert beyond.with_dot(Dot("a", 4)) == vv(a=5)  # the gap filled: canonical again
    assert v == vv(a=3)  # immutable


def test_dots_beyond_are_canonical():
    assert VersionVector({"a": 3}, [Dot("a", 4), Dot("a", 6)]) == VersionVector(
        {"a": 4}, [Dot("a", 6)]
    )
    assert VersionVector({}, [Dot("a", 1), Dot("a", 2)]) == vv(a=2)
    assert VersionVector({"a": 5}, [Dot("a", 2)]) == vv(a=5)  # covered already
    assert VersionVector({}, [Dot("b", 3)]) != vv(b=3)
    assert hash(VersionVector({"a": 3}, [Dot("a", 4)])) == hash(vv(a=4))


class _Known:
    def __init__(self, *dots: Dot) -> None:
        self.dots = set(dots)

    def contains_range(self, node: str, first: int, last: int) -> bool:
        return all(Dot(node, c) in self.dots for c in range(first, last + 1))


def test_fold_raises_a_counter_only_over_known_dots():
    v = VersionVector({"a": 3}, [Dot("a", 7), Dot("b", 4)])
    # a:4..6 known (of other keys, or superseded): a:7 folds; b:1..3 unknown: b:4 stays.
    known = _Known(*(Dot("a", c) for c in range(1, 8)), Dot("b", 4))
    folded = v.fold(known)
    assert folded == VersionVector({"a": 7}, [Dot("b", 4)])
    assert not folded.covers(Dot("b", 2))
    assert v.fold(_Known()) == v
    assert vv(a=2).fold(_Known()) == vv(a=2)


def test_total_examples():
    assert EMPTY.total() == 0
    assert vv(a=3, b=4).total() == 7


# -- laws ----------------------------------------------------------------------------------


@given(version_vectors, version_vectors)
def test_merge_is_commutative(x, y):
    assert x.merge(y) == y.merge(x)


@given(version_vectors, version_vectors, version_vectors)
def test_merge_is_associative(x, y, z):
    assert x.merge(y).merge(z) == x.merge(y.merge(z))


@given(version_vectors)
def test_merge_is_idempotent(x):
    assert x.merge(x) == x
    assert x.merge(EMPTY) == x == EMPTY.merge(x)


UNIVERSE = [Dot(n, c) for n in SMALL_NODES for c in range(1, 25)]


def covered(x: VersionVector) -> set[Dot]:
    return {dot for dot in UNIVERSE if x.covers(dot)}


@given(version_vectors, version_vectors)
def test_merge_is_the_least_upper_bound(x, y):
    m = x.merge(y)
    assert m.dominates(x) and m.dominates(y)
    assert covered(m) == covered(x) | covered(y)
    assert m.total() <= x.total() + y.total()


@given(version_vectors)
def test_total_counts_the_dots_covered(x):
    assert x.total() == len(covered(x))


@given(version_vectors, dot_sets)
def test_fold_only_adds_known_dots(x, known_dots):
    known = Knowledge.of_dots(known_dots)
    folded = x.fold(known)
    assert covered(folded) >= covered(x)
    assert covered(folded) - covered(x) <= known_dots
    assert folded.fold(known) == folded


@given(version_vectors, version_vectors)
def test_merge_does_not_change_its_inputs(x, y):
    before_x, before_y = dict(x), dict(y)
    x.merge(y)
    assert dict(x) == before_x and dict(y) == before_y


@given(version_vectors, version_vectors)
def test_merge_accepts_plain_mappings(x, y):
    assert x.merge(dict(y)) == x.merge(VersionVector(dict(y)))  # a plain map has no dots


@given(version_vectors, version_vectors)
def test_compare_is_consistent_with_dominates(x, y):
    ordering = x.compare(y)
    ge, le = x.dominates(y), y.dominates(x)
    assert (ordering is Ordering.EQUAL) == (x == y) == (ge and le)
    assert (ordering is Ordering.AFTER) == (ge and not le)
    assert (ordering is Ordering.BEFORE) == (le and not ge)
    assert (ordering is Ordering.CONCURRENT) == (not ge and not le)


@given(version_vectors, version_vectors)
def test_compare_is_antisymmetric(x, y):
    opposite = {
        Ordering.EQUAL: Ordering.EQUAL,
        Ordering.BEFORE: Ordering.AFTER,
        Ordering.AFTER: Ordering.BEFORE,
        Ordering.CONCURRENT: Ordering.CONCURRENT,
    }
    assert y.compare(x) is opposite[x.compare(y)]


@given(version_vectors, version_vectors)
def test_dominates_is_set_inclusion(x, y):
    assert x.dominates(y) == (covered(x) >= covered(y))


@given(version_vectors, version_vectors)
def test_strict_order_grows_the_total(x, y):
    if x.compare(y) is Ordering.AFTER:
        assert x.total() > y.total()


@given(version_vectors, dots)
def test_covers_is_counter_comparison_or_a_dot_beyond(x, dot):
    assert x.covers(dot) == (x.get(dot.node) >= dot.counter or dot in x.dots)


@given(version_vectors, dots)
def test_with_dot(x, dot):
    y = x.with_dot(dot)
    assert covered(y) == covered(x) | {dot}
    assert y == x.merge(VersionVector({}, [dot]))
    if x.covers(dot):
        assert y == x
    else:
        assert y.compare(x) is Ordering.AFTER
        assert y.total() == x.total() + 1


@given(version_vectors, version_vectors)
def test_equal_vectors_hash_equal(x, y):
    if x == y:
        assert hash(x) == hash(y)
    assert (x == y) == (covered(x) == covered(y))
