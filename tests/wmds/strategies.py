"""Shared hypothesis strategies for the replication core's tests.

Two kinds of records are generated:

- `records()`: arbitrary well-formed records (any context that does not cover the record's own
  dot), good for the codec, which must carry anything valid.
- `histories()`: the versions a team of writers could really produce, by simulating writers
  that learn some of each other's versions and then write. Only such causally consistent
  versions obey the laws the store relies on (supersession is transitive, rank grows along it).
"""

from __future__ import annotations

import operator
import string

from hypothesis import settings
from hypothesis import strategies as st

from wmds.core.dot import Dot
from wmds.core.ids import KEY_DEPTH_MAX
from wmds.core.knowledge import Knowledge
from wmds.core.record import Record
from wmds.core.vclock import VersionVector

MAX_COUNTER = 2**63 - 1
TOPIC = "test"


def fewer_examples(divisor: int = 3) -> settings:
    """A fraction of the active profile's examples, for the tests whose examples are costly."""
    return settings(max_examples=max(10, settings().max_examples // divisor))


# A few node ids, so that generated dots and vectors often share origins.
SMALL_NODES = ("a", "b", "c", "d")

_ALNUM = string.ascii_letters + string.digits
_LOWER = string.ascii_lowercase + string.digits


def _word(first: str, rest: str, max_rest: int) -> st.SearchStrategy[str]:
    return st.builds(operator.add, st.sampled_from(first), st.text(rest, max_size=max_rest))


node_ids = _word(_ALNUM, _ALNUM + "._-", 31)
small_node_ids = st.sampled_from(SMALL_NODES)
topics = _word(string.ascii_lowercase, _LOWER + "._-", 31)

segments = st.text(_ALNUM + "._:@+=~-", min_size=1, max_size=12)
keys = st.lists(segments, min_size=1, max_size=4).map(lambda s: "/" + "/".join(s))
deep_keys = (
    st.lists(segments, min_size=1, max_size=KEY_DEPTH_MAX)
    .map(lambda s: "/" + "/".join(s))
    .filter(lambda k: len(k) <= 256)
)
SMALL_KEYS = ("/k", "/k/a", "/k/b", "/ka", "/z")
small_keys = st.sampled_from(SMALL_KEYS)

# -- values --------------------------------------------------------------------------------

text = st.text(st.characters(codec="utf-8"), max_size=20)
field_names = st.text(st.characters(codec="utf-8"), max_size=12)
scalars = (
    st.none()
    | st.booleans()
    | st.integers(-(2**63), 2**64 - 1)
    | st.floats(allow_nan=False, allow_infinity=False)
    | text
    | st.binary(max_size=32)
)
json_items = st.recursive(
    scalars,
    lambda children: (
        st.lists(children, max_size=4) | st.dictionaries(field_names, children, max_size=4)
    ),
    max_leaves=8,
)
values = st.dictionaries(field_names, json_items, max_size=4)
"""JSON objects (the values of records), with bytes, nested lists and objects."""

small_values = st.builds(lambda n: {"v": n}, st.integers(0, 1000))
flat_values = st.dictionaries(field_names, scalars, max_size=3)
"""Cheaper values (no nesting) for tests that need many records."""


def nested(depth: int, leaf: object = 1) -> dict:
    """A value whose innermost leaf sits `depth` levels below the top object."""
    item = leaf
    for level in range(depth - 1):
        item = [item] if level % 2 else {"x": item}
    return {"x": item}


# -- dots, vectors, knowledge --------------------------------------------------------------

counters = st.integers(1, 20)
dots = st.builds(Dot, small_node_ids, counters)
dot_sets = st.frozensets(dots, max_size=25)
version_vectors = st.builds(
    VersionVector,
    st.dictionaries(small_node_ids, st.integers(0, 10)),
    st.frozensets(dots, max_size=4) | st.just(frozenset()),
)
"""Vectors, some with dots beyond their counters."""
knowledges = dot_sets.map(Knowledge.of_dots)


@st.composite
def knowledge_with_dots(draw, nodes=small_node_ids, counter=counters) -> tuple[Knowledge, set]:
    """A knowledge and the set of dots it must hold (built in a random insertion order)."""
    dots_ = draw(st.lists(st.builds(Dot, nodes, counter), max_size=25))
    return Knowledge.of_dots(dots_), set(dots_)


@st.composite
def wire_knowledges(draw) -> Knowledge:
    """Knowledge as it crosses the wire: any origins, bases up to 2**63 - 1, a few exceptions."""
    entries = draw(
        st.lists(
            st.tuples(
                small_node_ids | node_ids,
                st.integers(0, 40) | st.integers(0, MAX_COUNTER - 100),
                st.lists(st.integers(2, 60), max_size=6),
            ),
            max_size=6,
            unique_by=lambda entry: entry[0],
        )
    )
    return Knowledge.from_entries((n, b, tuple(b + x for x in exc)) for n, b, exc in entries)


# -- arbitrary records (for the codec) -----------------------------------------------------


@st.composite
def records(draw, topic: str = TOPIC, origins=None) -> Record:
    """A well-formed record: its context never covers its own dot."""
    origin = draw(origins if origins is not None else small_node_ids | node_ids)
    counter = draw(st.integers(1, 50) | st.integers(1, MAX_COUNTER))
    context = draw(
        st.dictionaries(
            small_node_ids | node_ids, st.integers(1, 50) | st.integers(1, MAX_COUNTER), max_size=4
        )
    )
    if origin in context or draw(st.booleans()):
        own = draw(st.integers(0, counter - 1))
        context[origin] = own
    beyond = draw(st.lists(st.builds(Dot, small_node_ids | st.just(origin), counters), max_size=3))
    beyond = [d for d in beyond if d.node != origin or d.counter < counter]
    value = draw(st.none() | flat_values | values)
    key = draw(small_keys | keys)
    signature = draw(st.none() | st.binary(min_size=64, max_size=64))
    return Record(
        topic, key, value, Dot(origin, counter), VersionVector(context, beyond), signature
    )


def record_lists(topic: str = TOPIC, max_size: int = 10):
    """Records of one topic with distinct dots."""
    return st.lists(records(topic), max_size=max_size, unique_by=lambda r: r.dot)


# -- causally consistent histories (for Record laws and the store) -------------------------


def _learn(held: list[Record], record: Record) -> list[Record]:
    """A writer's view of one key after it learns `record`: the maximal versions."""
    if any(v.dot == record.dot or v.supersedes(record) for v in held):
        return held
    return [v for v in held if not record.supersedes(v)] + [record]


@st.composite
def histories(
    draw,
    nodes: tuple[str, ...] = ("a", "b", "c"),
    key_pool: tuple[str, ...] = ("/k",),
    max_writes: int = 10,
    tombstones: bool = True,
    topic: str = TOPIC,
) -> list[Record]:
    """Every version a few writers produced for some keys, in the order they were written.

    Before each write, the writer learns some of the versions written so far (as if they
    had arrived over the network), then writes a version superseding all it holds.
    """
    counters_: dict[str, int] = dict.fromkeys(nodes, 0)
    views: dict[str, dict[str, list[Record]]] = {n: {} for n in nodes}
    written: list[Record] = []
    for _ in range(draw(st.integers(1, max_writes))):
        node = draw(st.sampled_from(nodes))
        if written:
            for record in draw(st.lists(st.sampled_from(written), max_size=3)):
                view = views[node]
                view[record.key] = _learn(view.get(record.key, []), record)
        key = draw(st.sampled_from(key_pool))
        context = VersionVector()
        for version in views[node].get(key, []):
            context = context.merge(version.context).with_dot(version.dot)
        counters_[node] += 1
        tombstone = tombstones and bool(views[node].get(key)) and draw(st.integers(0, 4)) == 0
        value = None if tombstone else {"v": draw(st.integers(0, 99)), "by": node}
        record = Record(topic, key, value, Dot(node, counters_[node]), context)
        views[node][key] = [record]
        written.append(record)
    return written


def maximal(versions: list[Record]) -> set[Dot]:
    """The oracle: the dots of the versions no other version of the same key supersedes."""
    return {
        v.dot
        for v in versions
        if not any(w.key == v.key and w.dot != v.dot and w.supersedes(v) for w in versions)
    }
