"""VersionVector (wmds.core.vclock) and Dot: compare, merge and their lattice laws."""

from __future__ import annotations

import pytest
from hypothesis import given

from tests.wmds.strategies import SMALL_NODES, dots, version_vectors
from wmds.core.dot import Dot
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
    assert v.with_dot(Dot("a", 5)) == vv(a=5)
    assert v.with_dot(Dot("b", 1)) == vv(a=3, b=1)
    assert v == vv(a=3)  # immutable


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


@given(version_vectors, version_vectors)
def test_merge_is_the_least_upper_bound(x, y):
    m = x.merge(y)
    assert m.dominates(x) and m.dominates(y)
    for node in SMALL_NODES:
        assert m.get(node) == max(x.get(node), y.get(node))
    assert m.total() <= x.total() + y.total()


@given(version_vectors, version_vectors)
def test_merge_does_not_change_its_inputs(x, y):
    before_x, before_y = dict(x), dict(y)
    x.merge(y)
    assert dict(x) == before_x and dict(y) == before_y


@given(version_vectors, version_vectors)
def test_merge_accepts_plain_mappings(x, y):
    assert x.merge(dict(y)) == x.merge(y)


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
def test_dominates_is_pointwise(x, y):
    assert x.dominates(y) == all(x.get(n) >= y.get(n) for n in SMALL_NODES)


@given(version_vectors, version_vectors)
def test_strict_order_grows_the_total(x, y):
    if x.compare(y) is Ordering.AFTER:
        assert x.total() > y.total()


@given(version_vectors, dots)
def test_covers_is_counter_comparison(x, dot):
    assert x.covers(dot) == (x.get(dot.node) >= dot.counter)


@given(version_vectors, dots)
def test_with_dot(x, dot):
    y = x.with_dot(dot)
    assert y.covers(dot)
    assert y.dominates(x)
    assert y == x.merge({dot.node: dot.counter})
    if x.covers(dot):
        assert y == x
    else:
        assert y.compare(x) is Ordering.AFTER
        assert y.total() == x.total() - x.get(dot.node) + dot.counter


@given(version_vectors, version_vectors)
def test_equal_vectors_hash_equal(x, y):
    if x == y:
        assert hash(x) == hash(y)
    assert (x == y) == (dict(x) == dict(y))
