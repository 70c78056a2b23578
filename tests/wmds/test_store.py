"""TopicStore (wmds.core.store): local writes, merging remote records, reads, persistence seam."""

from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st

from tests.wmds.strategies import (
    TOPIC,
    dot_sets,
    histories,
    maximal,
    small_keys,
    small_values,
)
from wmds.core.codec import value_size
from wmds.core.dot import Dot
from wmds.core.errors import LimitError, ValidationError
from wmds.core.ids import key_in_subtree
from wmds.core.knowledge import Knowledge
from wmds.core.record import Record
from wmds.core.store import TopicStore
from wmds.core.vclock import VersionVector

MiB = 1024 * 1024
KEY_POOL = ("/k", "/k/a", "/z")


def store(node: str = "me", **kwargs) -> TopicStore:
    return TopicStore(TOPIC, node, **kwargs)


def rec(node, counter, context=None, value=None, key="/k") -> Record:
    value = {"by": node, "n": counter} if value is None else value
    return Record(TOPIC, key, value, Dot(node, counter), VersionVector(context or {}))


def held(s: TopicStore, key: str = "/k") -> set[Dot]:
    entry = s.get(key)
    return set() if entry is None else {v.dot for v in entry.versions}


def state(s: TopicStore) -> tuple:
    """Everything observable about a store's contents."""
    entries = {}
    for key in s.keys(include_deleted=True):
        entry = s.get(key)
        assert entry is not None
        entries[key] = tuple(v.dot for v in entry.versions)
    return entries, list(s.knowledge.entries()), len(s)


# -- local writes and reads ----------------------------------------------------------------


def test_rejects_an_invalid_topic():
    with pytest.raises(ValidationError, match="topic"):
        TopicStore("Bad Topic", "me")


def test_put_get():
    s = store()
    assert s.get("/k") is None and len(s) == 0 and s.counter == 0
    r = s.put("/k", {"x": 1})
    assert r == Record(TOPIC, "/k", {"x": 1}, Dot("me", 1), VersionVector())
    entry = s.get("/k")
    assert entry is not None and entry.value == {"x": 1} and entry.versions == (r,)
    assert not entry.conflict and not entry.deleted
    assert s.counter == 1 and s.knowledge.contains(r.dot) and s.record(r.dot) is r
    r2 = s.put("/k", {"x": 2})
    assert r2.dot == Dot("me", 2) and r2.context == VersionVector({"me": 1})
    assert r2.supersedes(r)
    assert s.get("/k").versions == (r2,) and s.record(r.dot) is None and len(s) == 1
    assert s.knowledge.contains(r.dot)  # superseded, but still known


def test_counters_are_per_store_not_per_key():
    s = store()
    assert [s.put(k, {}).dot.counter for k in ("/a", "/b", "/a")] == [1, 2, 3]


def test_delete():
    s = store()
    assert s.delete("/k") is None and s.counter == 0
    s.put("/k", {"x": 1})
    s.put("/k/a", {"x": 1})
    t = s.delete("/k")
    assert t is not None and t.tombstone and t.context == VersionVector({"me": 1})
    entry = s.get("/k")
    assert entry is not None and entry.deleted and entry.value is None
    assert s.keys() == ["/k/a"]
    assert s.keys(include_deleted=True) == ["/k", "/k/a"]
    back = s.put("/k", {"x": 3})  # a put after a delete supersedes the tombstone
    assert back.supersedes(t) and s.keys() == ["/k", "/k/a"]


def test_keys_with_prefix():
    s = store()
    for key in ("/a", "/a/b", "/a/b/c", "/ab", "/a-b", "/a.b", "/b", "/a/z"):
        s.put(key, {})
    s.delete("/a/z")
    assert s.keys() == ["/a", "/a-b", "/a.b", "/a/b", "/a/b/c", "/ab", "/b"]
    assert s.keys("/") == s.keys()
    assert s.keys("/a") == ["/a", "/a/b", "/a/b/c"]
    assert s.keys("/a/") == ["/a", "/a/b", "/a/b/c"]
    assert s.keys("/a", include_deleted=True) == ["/a", "/a/b", "/a/b/c", "/a/z"]
    assert s.keys("/a/b") == ["/a/b", "/a/b/c"]
    assert s.keys("/ab") == ["/ab"]
    assert s.keys("/c") == [] and s.keys("/0") == [] and s.keys("/zzz") == []
    with pytest.raises(ValidationError):
        s.keys("no-slash")


@given(st.lists(st.tuples(small_keys | st.sampled_from(["/k/a/b", "/k-a", "/k.a"]), st.booleans())))
def test_keys_match_brute_force(ops):
    s = store()
    alive: dict[str, bool] = {}
    for key, is_put in ops:
        if is_put:
            s.put(key, {})
            alive[key] = True
        elif s.delete(key) is not None:
            alive[key] = False
    for prefix in ("/", "/k", "/k/a", "/ka", "/z", "/q"):
        expected = sorted(k for k, live in alive.items() if live and key_in_subtree(k, prefix))
        assert s.keys(prefix) == expected
        everything = sorted(k for k in alive if key_in_subtree(k, prefix))
        assert s.keys(prefix, include_deleted=True) == everything


@pytest.mark.parametrize("key", ["", "k", "/", "/a/", "/a b", 3])
def test_put_rejects_invalid_keys(key):
    s = store()
    with pytest.raises(ValidationError, match="key"):
        s.put(key, {})
    with pytest.raises(ValidationError):
        s.delete(key)
    assert s.counter == 0 and len(s) == 0


@pytest.mark.parametrize("value", [None, [], {"x": float("nan")}, {1: 2}, {"x": {1, 2}}])
def test_put_rejects_invalid_values(value):
    s = store()
    with pytest.raises(ValidationError):
        s.put("/k", value)
    assert s.counter == 0 and len(s) == 0 and s.knowledge.count() == 0


def test_value_size_limit():
    s = store(max_value_bytes=1024, value_size=value_size)
    s.put("/k", {"b": b"x" * 1000})
    with pytest.raises(
        LimitError, match=r"value of /k is .* over the limit of 1024 bytes \(1\.0 KiB\)"
    ):
        s.put("/k", {"b": b"x" * 1024})
    assert s.counter == 1


def test_default_value_size_limit_is_4_mib():
    s = store(value_size=value_size)
    with pytest.raises(LimitError, match=r"over the limit of 4194304 bytes \(4\.0 MiB\)"):
        s.put("/big", {"b": b"\0" * (4 * MiB)})
    assert s.get("/big") is None
    s.put("/big", {"b": b"\0" * (4 * MiB - 64)})


def test_no_size_check_without_value_size():
    s = store(max_value_bytes=1024)
    s.put("/k", {"b": b"x" * 4096})


# -- remote records ------------------------------------------------------------------------


def test_concurrent_records_are_siblings_until_a_local_put():
    s = store()
    a1, b1 = rec("a", 1), rec("b", 1)
    assert s.apply(a1) and s.apply(b1)
    entry = s.get("/k")
    assert entry.conflict and {v.dot for v in entry.siblings} == {a1.dot, b1.dot}
    assert entry.winner == max((a1, b1), key=lambda r: r.rank)
    resolved = s.put("/k", {"resolved": True})
    assert resolved.context == VersionVector({"a": 1, "b": 1})
    assert resolved.supersedes(a1) and resolved.supersedes(b1)
    assert held(s) == {resolved.dot} and not s.get("/k").conflict
    assert s.record(a1.dot) is None and s.knowledge.contains(a1.dot)


def test_local_put_supersedes_only_what_it_has_seen():
    s = store()
    s.apply(rec("a", 1))
    mine = s.put("/k", {"x": 1})
    late = rec("b", 1)  # concurrent with mine: b had not seen it
    assert s.apply(late)
    assert held(s) == {mine.dot, late.dot}


def test_a_superseding_record_replaces_what_it_covers():
    s = store()
    s.apply(rec("a", 1))
    s.apply(rec("b", 1))
    assert s.apply(rec("c", 1, {"a": 1}))
    assert held(s) == {Dot("b", 1), Dot("c", 1)}
    assert s.apply(rec("a", 2, {"a": 1, "b": 1, "c": 1}))
    assert held(s) == {Dot("a", 2)}


def test_obsolete_record_is_ignored_but_known():
    s = store()
    assert s.apply(rec("b", 1, {"a": 1}))
    old = rec("a", 1)
    assert not s.apply(old)  # superseded by what we hold
    assert held(s) == {Dot("b", 1)} and s.knowledge.contains(old.dot)
    assert old not in s.missing_for(Knowledge())
    assert not s.apply(old)


def test_duplicate_apply_returns_false():
    s = store()
    r = rec("a", 1)
    assert s.apply(r)
    s.take_dirty()
    assert not s.apply(r)
    assert not s.take_dirty()
    assert held(s) == {r.dot} and len(s) == 1


def test_remote_record_with_our_id_bumps_our_counter():
    s = store("a")
    s.put("/x", {})
    assert s.apply(rec("a", 5))  # a write of ours we had lost
    assert s.counter == 5
    assert s.put("/y", {}).dot == Dot("a", 6)
    s.apply(rec("a", 3, key="/q"))  # lower counter: no change
    assert s.counter == 6
    assert not s.apply(rec("a", 1, key="/x"))  # already known: still no change
    assert s.counter == 6


def test_our_next_counter_arriving_from_elsewhere_is_not_reused():
    s = store("a")
    assert s.apply(rec("a", 1))
    assert s.counter == 1 and s.put("/k", {}).dot == Dot("a", 2)


def test_obsolete_own_record_still_bumps_the_counter():
    s = store("a")
    s.apply(rec("b", 1, {"a": 7}))
    assert not s.apply(rec("a", 7))
    assert s.counter == 7 and s.put("/k", {}).dot == Dot("a", 8)


def test_merged_knowledge_of_our_own_dots_is_never_reused():
    s = store("a")
    # Peers know a:1 and a:2 (superseded by b:1, so no record of ours comes back).
    s.apply(rec("b", 1, {"a": 2}))
    s.merge_knowledge(Knowledge.of_dots([Dot("a", 1), Dot("a", 2), Dot("b", 1)]))
    r = s.put("/other", {})
    assert r.dot.counter > 2


def test_a_context_naming_our_dots_raises_our_counter():
    s = store("a")
    # We wrote a:1..a:7 on /k and lost them; b's write superseding a:7 reaches us first.
    s.apply(rec("b", 1, {"a": 7}))
    r = s.put("/k", {"x": 1})
    assert not r.context.covers(r.dot)
    assert r.dot.counter > 7


def test_merge_knowledge():
    s = store()
    s.apply(rec("a", 1))
    s.take_dirty()
    assert s.merge_knowledge(Knowledge.of_dots([Dot("a", 1), Dot("a", 2)]))
    assert s.knowledge.contains(Dot("a", 2))
    assert s.take_dirty().knowledge
    assert not s.merge_knowledge(Knowledge.of_dots([Dot("a", 2)]))
    # a:2 is known but nothing held explains it (neither holds nor supersedes it): the
    # knowledge came from a responder that claimed more than it held, and the record is taken.
    assert s.apply(rec("a", 2))
    assert not s.apply(rec("a", 2))  # now held: a duplicate
    s.apply(rec("b", 1, {"a": 3}))
    s.merge_knowledge(Knowledge.of_dots([Dot("a", 3)]))
    assert not s.apply(rec("a", 3))  # known and superseded by b:1: never applied again


def test_winner_only_keeps_the_highest_rank():
    s = store(winner_only=True)
    a1, b1 = rec("a", 1), rec("b", 1)
    assert s.apply(a1)
    assert s.apply(b1)  # b1 outranks a1 (same history size, larger dot)
    assert held(s) == {b1.dot}
    assert not s.apply(rec("a", 1))  # duplicate
    c = rec("c", 1, {"a": 1})  # history 2: outranks b1
    assert s.apply(c) and held(s) == {c.dot}
    assert not s.apply(rec("a", 2))  # concurrent, lower rank: dropped, but known
    assert s.knowledge.contains(Dot("a", 2)) and held(s) == {c.dot}


# -- merge properties over causally consistent histories -----------------------------------

history_permutations = histories(key_pool=KEY_POOL, max_writes=10).flatmap(
    lambda vs: st.tuples(st.just(vs), st.permutations(vs), st.permutations(vs))
)


def expected_maximal(versions: list[Record]) -> dict[str, set[Dot]]:
    by_key: dict[str, set[Dot]] = {}
    for key in {v.key for v in versions}:
        by_key[key] = maximal([v for v in versions if v.key == key])
    return by_key


@given(history_permutations)
def test_any_order_yields_exactly_the_maximal_versions(case):
    versions, order1, order2 = case
    results = []
    for order in (order1, order2):
        s = store()
        for record in order:
            changed = s.apply(record)
            assert changed == (record.dot in held(s, record.key))
        for key, dots in expected_maximal(versions).items():
            assert held(s, key) == dots
            entry = s.get(key)
            order = [v.precedence for v in entry.versions]  # live first, then by rank
            assert order == sorted(order, reverse=True)
        assert s.knowledge == Knowledge.of_dots(v.dot for v in versions)
        results.append(state(s))
    assert results[0] == results[1]


@given(history_permutations, st.data())
def test_duplicates_and_replays_change_nothing(case, data):
    versions, order, _ = case
    s = store()
    for record in order:
        s.apply(record)
    before = state(s)
    for record in data.draw(st.lists(st.sampled_from(versions), max_size=10)):
        assert not s.apply(record)
    assert state(s) == before


@given(history_permutations)
def test_winner_only_converges_to_the_highest_rank(case):
    versions, order1, order2 = case
    results = []
    for order in (order1, order2):
        s = store(winner_only=True)
        for record in order:
            s.apply(record)
        for key in {v.key for v in versions}:
            best = max((v for v in versions if v.key == key), key=lambda v: v.rank)
            assert held(s, key) == {best.dot}
            assert s.get(key).winner == best and not s.get(key).conflict
        results.append(state(s))
    assert results[0] == results[1]


@given(history_permutations, st.sampled_from(KEY_POOL), small_values)
def test_local_put_supersedes_every_sibling_seen(case, key, value):
    _, order, _ = case
    s = store()
    for record in order[: len(order) // 2 + 1]:
        s.apply(record)
    before = held(s, key)
    r = s.put(key, value)
    assert held(s, key) == {r.dot}
    assert all(r.context.covers(dot) for dot in before)
    assert r.dot.node == "me" and not r.context.covers(r.dot)


@given(history_permutations, dot_sets)
def test_missing_for(case, known):
    _, order, _ = case
    s = store()
    for record in order:
        s.apply(record)
    knowledge = Knowledge.of_dots(known)
    found = s.missing_for(knowledge)
    assert [r.dot for r in found] == sorted(r.dot for r in s.records() if r.dot not in known)
    assert all(s.record(r.dot) is r for r in found)
    assert s.missing_for(s.knowledge) == []


# -- persistence seam ----------------------------------------------------------------------


def test_take_dirty_reports_added_and_removed():
    s = store()
    assert not s.take_dirty()
    r1 = s.put("/k", {"x": 1})
    d = s.take_dirty()
    assert d and d.added == {r1.dot: r1} and d.removed == set() and d.knowledge and d.counter
    r2 = s.put("/k", {"x": 2})
    d = s.take_dirty()
    assert d.added == {r2.dot: r2} and d.removed == {r1.dot}
    r3 = s.put("/k", {"x": 3})
    r4 = s.put("/k", {"x": 4})  # r3 came and went between two takes: reported as neither
    d = s.take_dirty()
    assert d.added == {r4.dot: r4} and d.removed == {r2.dot} and r3.dot not in d.removed
    assert not s.take_dirty()


def test_take_dirty_after_remote_records():
    s = store()
    s.apply(rec("a", 1))
    s.take_dirty()
    assert s.apply(rec("b", 1, {"a": 2}))
    d = s.take_dirty()
    assert d.knowledge and not d.counter
    assert Dot("a", 1) in d.removed


@given(history_permutations, st.lists(st.booleans(), max_size=12), st.sampled_from(KEY_POOL))
def test_dirty_deltas_replay_to_the_records_held(case, takes, key):
    """Applying every delta to a saved copy always gives exactly the records held."""
    _, order, _ = case
    s = store()
    saved: dict[Dot, Record] = {}

    def save():
        d = s.take_dirty()
        assert not (set(d.added) & d.removed)
        for dot in d.removed:
            del saved[dot]
        saved.update(d.added)

    for record, take in zip(order, takes + [False] * len(order), strict=False):
        s.apply(record)
        if take:
            save()
    s.put(key, {"local": 1})
    save()
    assert saved == {r.dot: r for r in s.records()}


@given(history_permutations, st.sampled_from(KEY_POOL))
def test_load_restores(case, key):
    _, order, _ = case
    s = store()
    for record in order:
        s.apply(record)
    s.put("/local", {"n": 1})
    restored = store()
    restored.load(list(s.records()), s.knowledge.copy(), s.counter)
    assert state(restored) == state(s)
    assert restored.counter == s.counter and not restored.take_dirty()
    for k in s.keys(include_deleted=True):
        assert restored.get(k) == s.get(k)
    assert restored.missing_for(Knowledge()) == s.missing_for(Knowledge())
    assert restored.put(key, {}) == s.put(key, {})


def test_record_lookup_and_len():
    s = store()
    r = s.put("/k", {})
    s.apply(rec("b", 1))
    assert len(s) == 2 and s.record(r.dot) is r and s.record(Dot("x", 1)) is None
    assert sorted(x.dot for x in s.records()) == [Dot("b", 1), r.dot]


# -- writes with the context their writer read ---------------------------------------------


def test_a_write_with_a_stale_context_keeps_what_its_writer_did_not_see():
    """The lost update: read, someone else writes, write with the old read's context."""
    s = store()
    s.apply(rec("a", 1))
    read = s.get("/k")
    assert read is not None and read.context == VersionVector({"a": 1})
    s.apply(rec("b", 1, {"a": 1}))  # written meanwhile, by someone who saw a:1
    mine = s.put("/k", {"edit": "mine"}, read.context)
    assert mine.context == VersionVector({"a": 1})
    assert held(s) == {Dot("b", 1), mine.dot}  # both edits kept
    # A write with the context of a read of both ends the conflict.
    both = s.get("/k")
    assert both is not None and both.conflict
    resolved = s.put("/k", {"edit": "merged"}, both.context)
    assert held(s) == {resolved.dot}


def test_a_blind_write_supersedes_everything_held():
    s = store()
    s.apply(rec("a", 1))
    s.apply(rec("b", 1))
    r = s.put("/k", {"x": 1})
    assert held(s) == {r.dot} and r.context == VersionVector({"a": 1, "b": 1})


def test_a_write_with_the_empty_context_supersedes_nothing():
    s = store()
    s.apply(rec("a", 1))
    r = s.put("/k", {"x": 1}, VersionVector())
    assert held(s) == {Dot("a", 1), r.dot}


def test_a_context_is_closed_over_what_the_versions_it_covers_had_read():
    """A context cut short (it names b:1 but not a:1, which b:1 superseded) still supersedes
    a:1 wherever it arrives first: supersession stays transitive."""
    s = store()
    s.apply(rec("b", 1, {"a": 1}))
    r = s.put("/k", {"x": 1}, VersionVector({"b": 1}))
    assert r.context.covers(Dot("a", 1)) and r.context.covers(Dot("b", 1))
    elsewhere = store("other")
    elsewhere.apply(rec("a", 1))
    elsewhere.apply(r)
    assert held(elsewhere) == {r.dot}


def test_same_origin_siblings_are_not_folded_over_by_a_reader_that_lacks_one():
    """Two clients of node a wrote concurrently (a:2 and a:3, both having read a:1). A node
    that holds a:3 but has not received a:2 yet must not claim a:2 in a read's context: a
    version vector {a:3} would cover it, and a write with it would drop a:2 unseen."""
    a2 = rec("a", 2, {"a": 1})
    a3 = rec("a", 3, {"a": 1})
    s = store()
    s.apply(rec("a", 1))
    s.apply(a3)  # a:1 was superseded by both; a:2 still travelling
    read = s.get("/k")
    assert read is not None and not read.context.covers(Dot("a", 2))
    mine = s.put("/k", {"x": 1}, read.context)
    s.apply(a2)
    assert held(s) == {Dot("a", 2), mine.dot}
    # Once a:2 is known, a read covers both with a plain version vector.
    again = s.get("/k")
    assert again is not None and again.context == VersionVector({"a": 3, "me": 1})


def test_a_read_context_is_compact_when_nothing_is_missing():
    """Counters are per topic: a:1 and a:7 of one key, a:2..6 of other keys. Once a:2..6
    are known, the context is the plain vector {a:7}, as before contexts were read."""
    s = store()
    s.apply(rec("a", 1))
    s.apply(rec("a", 7, {"a": 1}))
    gap = s.get("/k")
    assert gap is not None and gap.context.dots == {Dot("a", 7)}
    for counter in range(2, 7):
        s.apply(rec("a", counter, key="/other"))
    full = s.get("/k")
    assert full is not None and full.context == VersionVector({"a": 7})
    assert not full.context.dots


def test_a_context_naming_writes_this_node_never_made_is_refused():
    s = store()
    s.put("/k", {"x": 1})
    with pytest.raises(ValidationError, match="never made"):
        s.put("/k", {"x": 2}, VersionVector({"me": 5}))
    with pytest.raises(ValidationError, match="never made"):
        s.delete("/k", VersionVector({}, [Dot("me", 9)]))
    assert held(s) == {Dot("me", 1)} and s.counter == 1


def test_delete_with_a_context_keeps_concurrent_versions():
    s = store()
    s.apply(rec("a", 1))
    read = s.get("/k")
    assert read is not None
    s.apply(rec("b", 1, {"a": 1}))
    tomb = s.delete("/k", read.context)
    assert tomb is not None and tomb.tombstone
    assert held(s) == {Dot("b", 1), tomb.dot}
    entry = s.get("/k")
    assert entry is not None and not entry.deleted  # b's edit is still live
    # A delete with a context of a key not held here writes the tombstone anyway.
    t = s.delete("/never", VersionVector({"x": 4}))
    assert t is not None and t.context == VersionVector({"x": 4})
    assert s.delete("/never/blind") is None


def test_put_many_with_contexts():
    s = store()
    s.apply(rec("a", 1))
    s.apply(rec("a", 2, key="/z"))
    read = s.get("/k")
    assert read is not None
    s.apply(rec("b", 1, {"a": 1}))
    records = s.put_many(
        [("/k", {"x": 1}), ("/z", {"y": 1}), ("/k", {"x": 2})], {"/k": read.context}
    )
    assert held(s) == {Dot("b", 1), records[2].dot}  # the second /k write superseded the first
    assert held(s, "/z") == {records[1].dot}  # blind
    with pytest.raises(ValidationError, match="never made"):
        s.put_many([("/k", {"x": 3})], {"/k": VersionVector({"me": 99})})


def test_winner_only_write_with_a_stale_context_follows_the_rank():
    s = store(winner_only=True)
    s.apply(rec("a", 1))
    stale = s.get("/k")
    assert stale is not None
    for counter in range(2, 5):
        s.apply(rec("a", counter, {"a": counter - 1}))
    r = s.put("/k", {"x": 1}, stale.context)
    # The held a:4 has read more than this write (rank 4 > 2): it stays the one version.
    assert held(s) == {Dot("a", 4)} and s.knowledge.contains(r.dot)
    other = store("o", winner_only=True)
    for counter in range(1, 5):
        other.apply(rec("a", counter, {"a": counter - 1} if counter > 1 else None))
    other.apply(r)
    assert held(other) == {Dot("a", 4)}  # the same on every replica


def test_a_live_sibling_wins_over_a_concurrent_tombstone_that_outranks_it():
    """A delete made from a stale read must not hide the edit it did not see."""
    s = store()
    s.apply(rec("a", 1))
    stale = s.get("/k")
    assert stale is not None
    s.apply(rec("b", 1, {"a": 1}, value={"edit": "b"}))
    s.apply(rec("c", 5, key="/other"))  # history elsewhere: the tombstone will outrank b:1
    tomb = s.delete("/k", stale.context.merge(VersionVector({"c": 5})))
    assert tomb is not None and tomb.rank > rec("b", 1, {"a": 1}).rank
    entry = s.get("/k")
    assert entry is not None and entry.conflict and not entry.deleted
    assert entry.winner.dot == Dot("b", 1) and entry.value == {"edit": "b"}
    assert entry.versions[1] == tomb
