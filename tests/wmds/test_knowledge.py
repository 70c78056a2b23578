"""Knowledge (wmds.core.knowledge): a concise set of dots, checked against a Python set."""

from __future__ import annotations

import itertools

from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.stateful import RuleBasedStateMachine, invariant, rule

from tests.wmds.strategies import dot_sets, dots, knowledge_with_dots, small_node_ids
from wmds.core.dot import Dot
from wmds.core.knowledge import Knowledge


def dots_of(knowledge: Knowledge, upto: int = 40) -> set[Dot]:
    """Brute-force enumeration of the dots a knowledge holds (counters up to `upto`)."""
    return {
        Dot(node, counter)
        for node in knowledge.nodes()
        for counter in range(1, max(upto, knowledge.max_counter(node)) + 1)
        if knowledge.contains(Dot(node, counter))
    }


def expand(ranges) -> list[Dot]:
    return [Dot(node, c) for node, first, last in ranges for c in range(first, last + 1)]


def check_invariants(knowledge: Knowledge, model: set[Dot]) -> None:
    assert dots_of(knowledge) == model
    assert knowledge.count() == len(model)
    assert knowledge.nodes() == sorted({d.node for d in model})
    for node, base, exceptions in knowledge.entries():
        counters = sorted(d.counter for d in model if d.node == node)
        contiguous = 0
        while contiguous < len(counters) and counters[contiguous] == contiguous + 1:
            contiguous += 1
        assert base == contiguous  # compaction: everything contiguous folds into the base
        assert list(exceptions) == counters[contiguous:]
        assert all(c > base + 1 for c in exceptions)
        assert knowledge.has_gaps(node) == bool(exceptions)
        assert knowledge.max_counter(node) == counters[-1]
    assert knowledge.has_gaps() == any(knowledge.exceptions(n) for n in knowledge.nodes())


# -- examples ------------------------------------------------------------------------------


def test_empty():
    k = Knowledge()
    assert k.count() == 0 and k.nodes() == [] and list(k.entries()) == []
    assert not k.contains(Dot("a", 1)) and Dot("a", 1) not in k
    assert not k.has_gaps() and not k.has_gaps("a")
    assert k.base("a") == 0 and k.exceptions("a") == () and k.max_counter("a") == 0
    assert k.covers(Knowledge()) and k == Knowledge()
    assert repr(k) == "Knowledge()"


def test_add_and_contains():
    k = Knowledge()
    assert k.add(Dot("a", 1))
    assert not k.add(Dot("a", 1))  # already known
    assert k.add(Dot("a", 3))
    assert Dot("a", 1) in k and Dot("a", 3) in k and Dot("a", 2) not in k
    assert k.base("a") == 1 and k.exceptions("a") == (3,) and k.has_gaps("a") and k.has_gaps()
    assert not k.has_gaps("b")
    assert repr(k) == "Knowledge(a:1+[3])"
    assert k.add(Dot("a", 2))  # fills the gap: compaction
    assert k.base("a") == 3 and k.exceptions("a") == () and not k.has_gaps()
    assert k.count() == 3


def test_add_range():
    k = Knowledge.of_dots([Dot("a", 9)])
    k.add_range("a", 2, 5)
    assert k.exceptions("a") == (2, 3, 4, 5, 9) and k.base("a") == 0
    k.add_range("a", 1, 1)
    assert k.base("a") == 5 and k.exceptions("a") == (9,)
    k.add_range("a", 3, 8)
    assert k.base("a") == 9 and not k.has_gaps()
    k.add_range("b", 4, 2)  # empty range
    assert k.nodes() == ["a"]


def test_compaction_in_reverse_order():
    k = Knowledge()
    for counter in range(10, 0, -1):
        k.add(Dot("a", counter))
    assert k.base("a") == 10 and k.exceptions("a") == () and not k.has_gaps()


def test_missing_examples():
    mine = Knowledge.of_dots([Dot("a", c) for c in (1, 2, 5, 8)])
    theirs = Knowledge.of_dots([Dot("a", c) for c in range(1, 11)] + [Dot("b", 1)])
    assert list(mine.missing(theirs)) == [("a", 3, 4), ("a", 6, 7), ("a", 9, 10), ("b", 1, 1)]
    assert list(theirs.missing(mine)) == []
    assert theirs.covers(mine) and not mine.covers(theirs)


def test_from_entries_normalises():
    k = Knowledge.from_entries([("a", 2, (3, 4, 7)), ("b", 0, (1, 2)), ("c", 0, ())])
    assert list(k.entries()) == [("a", 4, (7,)), ("b", 2, ())]
    assert k == Knowledge.of_dots(
        [Dot("a", c) for c in (1, 2, 3, 4, 7)] + [Dot("b", 1), Dot("b", 2)]
    )


def test_equality_is_not_hashable_identity():
    assert Knowledge.of_dots([Dot("a", 1)]) == Knowledge.of_dots([Dot("a", 1)])
    assert Knowledge.of_dots([Dot("a", 1)]) != Knowledge.of_dots([Dot("a", 2)])
    assert Knowledge() != {}
    assert Knowledge.__hash__ is None


def test_digest_examples():
    count, hash_ = Knowledge.of_dots([Dot("a", 1), Dot("a", 5)]).digest()
    assert count == 2 and isinstance(hash_, bytes) and len(hash_) == 8
    assert Knowledge().digest() == Knowledge().digest()
    # Cases that a naive concatenation would confuse.
    confusable = [
        [Dot("a", 1), Dot("b", 2)],
        [Dot("a", 12)],
        [Dot("a1", 2)],
        [Dot("ab", 2)],
        [Dot("a", 2), Dot("b", 1)],
    ]
    digests = {Knowledge.of_dots(d).digest()[1] for d in confusable}
    assert len(digests) == len(confusable)


def test_digests_of_equal_size_differ():
    """The hash tells apart knowledge of equal dot count (beacons compare only digests)."""
    variants = [Knowledge.of_dots([Dot(node, c)]) for node in "abcdefgh" for c in range(1, 33)]
    variants += [Knowledge.of_dots([Dot("a", c) for c in range(1, n + 1)]) for n in (2, 3)]
    hashes = {k.digest()[1] for k in variants}
    assert len(hashes) == len(variants)


def test_digest_follows_updates():
    k = Knowledge.of_dots([Dot("a", 1)])
    before = k.digest()
    k.add(Dot("a", 3))
    assert k.digest() != before
    other = Knowledge.of_dots([Dot("a", 1), Dot("a", 3)])
    assert k.digest() == other.digest()
    k.union(Knowledge.of_dots([Dot("a", 2)]))
    assert k.digest() == Knowledge.of_dots([Dot("a", c) for c in (1, 2, 3)]).digest()
    k.add_range("a", 4, 6)
    assert k.digest() == Knowledge.of_dots([Dot("a", c) for c in range(1, 7)]).digest()


# -- properties against a set model --------------------------------------------------------


@given(knowledge_with_dots())
def test_matches_the_set_of_dots_added(pair):
    knowledge, model = pair
    check_invariants(knowledge, model)


@given(st.lists(dots, max_size=25))
def test_add_reports_novelty(sequence):
    k, seen = Knowledge(), set()
    for dot in sequence:
        assert k.add(dot) == (dot not in seen)
        seen.add(dot)
    check_invariants(k, seen)


@given(small_node_ids, st.integers(1, 30), st.randoms(use_true_random=False))
def test_any_insertion_order_compacts_to_a_base(node, n, random):
    counters = list(range(1, n + 1))
    random.shuffle(counters)
    k = Knowledge()
    for counter in counters:
        k.add(Dot(node, counter))
    assert list(k.entries()) == [(node, n, ())]
    assert not k.has_gaps() and k.count() == n


@given(knowledge_with_dots(), dots)
def test_contains_is_monotone_under_add(pair, dot):
    k, model = pair
    before = {d for d in model | {dot} if k.contains(d)}
    k.add(dot)
    assert all(k.contains(d) for d in before)
    assert k.contains(dot)


@given(knowledge_with_dots(), knowledge_with_dots())
def test_union_is_set_union_and_monotone(pair_x, pair_y):
    (x, mx), (y, my) = pair_x, pair_y
    grew = x.union(y)
    check_invariants(x, mx | my)
    assert grew == (not my <= mx)
    check_invariants(y, my)  # the argument is untouched


@given(dot_sets, dot_sets)
def test_union_is_commutative(dx, dy):
    a, b = Knowledge.of_dots(dx), Knowledge.of_dots(dy)
    a.union(Knowledge.of_dots(dy))
    b.union(Knowledge.of_dots(dx))
    assert a == b


@given(dot_sets, dot_sets, dot_sets)
def test_union_is_associative(dx, dy, dz):
    left = Knowledge.of_dots(dx)
    left.union(Knowledge.of_dots(dy))
    left.union(Knowledge.of_dots(dz))
    inner = Knowledge.of_dots(dy)
    inner.union(Knowledge.of_dots(dz))
    right = Knowledge.of_dots(dx)
    right.union(inner)
    assert left == right


@given(dot_sets)
def test_union_is_idempotent(dx):
    k = Knowledge.of_dots(dx)
    assert not k.union(Knowledge.of_dots(dx))
    assert not k.union(k.copy())
    assert not k.union(Knowledge())
    assert k == Knowledge.of_dots(dx)


@given(knowledge_with_dots(), knowledge_with_dots())
def test_missing_is_set_difference(pair_x, pair_y):
    (x, mx), (y, my) = pair_x, pair_y
    ranges = list(x.missing(y))
    listed = expand(ranges)
    assert len(listed) == len(set(listed))  # no dot twice
    assert set(listed) == my - mx
    for _node, first, last in ranges:
        assert 1 <= first <= last
    assert ranges == sorted(ranges)
    assert x.covers(y) == (my <= mx)


@given(knowledge_with_dots(), knowledge_with_dots())
def test_missing_ranges_are_maximal(pair_x, pair_y):
    (x, _), (y, _) = pair_x, pair_y
    ranges = list(x.missing(y))
    for (n1, _, last), (n2, first, _) in itertools.pairwise(ranges):
        if n1 == n2:
            assert first > last + 1  # adjacent ranges would have been one


@given(knowledge_with_dots(), knowledge_with_dots())
def test_union_then_covers(pair_x, pair_y):
    (x, _), (y, _) = pair_x, pair_y
    x.union(y)
    assert x.covers(y) and list(x.missing(y)) == []


@given(knowledge_with_dots())
def test_covers_is_reflexive(pair):
    k, _ = pair
    assert k.covers(k) and k.covers(Knowledge())


@given(st.lists(dots, max_size=25), st.randoms(use_true_random=False))
def test_digest_ignores_insertion_order(sequence, random):
    shuffled = list(sequence)
    random.shuffle(shuffled)
    a, b = Knowledge.of_dots(sequence), Knowledge.of_dots(shuffled)
    assert a == b and a.digest() == b.digest()
    c = Knowledge()  # and however it was assembled
    for dot in shuffled:
        c.union(Knowledge.of_dots([dot]))
    assert c.digest() == a.digest()


@given(dot_sets, dot_sets)
def test_digest_differs_for_different_knowledge(dx, dy):
    x, y = Knowledge.of_dots(dx), Knowledge.of_dots(dy)
    assert (x.digest() == y.digest()) == (dx == dy)
    assert x.digest()[0] == len(dx)


@given(knowledge_with_dots())
def test_entries_round_trip(pair):
    k, model = pair
    again = Knowledge.from_entries(k.entries())
    assert again == k and again.digest() == k.digest()
    check_invariants(again, model)


@given(knowledge_with_dots(), dots)
def test_copy_is_independent(pair, dot):
    k, model = pair
    digest = k.digest()
    clone = k.copy()
    assert clone == k and clone.digest() == digest
    clone.add(dot)
    clone.union(Knowledge.of_dots([Dot("zz", 1), Dot("a", 99)]))
    check_invariants(k, model)
    assert k.digest() == digest
    k.add(Dot("yy", 3))
    assert not clone.contains(Dot("yy", 3))


# -- model-based: random sequences of add / add_range / union ------------------------------


class KnowledgeMachine(RuleBasedStateMachine):
    def __init__(self) -> None:
        super().__init__()
        self.knowledge = Knowledge()
        self.model: set[Dot] = set()

    @rule(dot=dots)
    def add(self, dot):
        assert self.knowledge.add(dot) == (dot not in self.model)
        self.model.add(dot)

    @rule(other=dot_sets)
    def union(self, other):
        assert self.knowledge.union(Knowledge.of_dots(other)) == (not other <= self.model)
        self.model |= other

    @rule(node=small_node_ids, first=st.integers(1, 20), length=st.integers(0, 5))
    def add_range(self, node, first, length):
        self.knowledge.add_range(node, first, first + length - 1)
        self.model |= {Dot(node, c) for c in range(first, first + length)}

    @rule(other=dot_sets)
    def missing(self, other):
        assert set(expand(self.knowledge.missing(Knowledge.of_dots(other)))) == other - self.model

    @rule()
    def round_trip(self):
        self.knowledge = Knowledge.from_entries(list(self.knowledge.entries()))

    @invariant()
    def matches_model(self):
        check_invariants(self.knowledge, self.model)
        assert self.knowledge.digest() == Knowledge.of_dots(self.model).digest()


KnowledgeMachine.TestCase.settings = settings(stateful_step_count=20)
TestKnowledgeMachine = KnowledgeMachine.TestCase
