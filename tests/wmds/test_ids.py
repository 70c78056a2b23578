"""Validation of node ids, topics, keys, prefixes, values and sizes (wmds.core.ids)."""

from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st

from tests.wmds.strategies import deep_keys, keys, nested, node_ids, topics, values
from wmds.core.errors import LimitError, ValidationError
from wmds.core.ids import (
    FIELD_NAME_MAX,
    KEY_DEPTH_MAX,
    KEY_MAX,
    NODE_ID_MAX,
    TOPIC_MAX,
    VALUE_DEPTH_MAX,
    check_key,
    check_node_id,
    check_prefix,
    check_size,
    check_topic,
    check_value,
    format_bytes,
    key_in_subtree,
)

MiB = 1024 * 1024

# -- node ids ------------------------------------------------------------------------------


@pytest.mark.parametrize("node_id", ["a", "o1", "robot-7", "ugv_2.alpha", "9", "A" * NODE_ID_MAX])
def test_valid_node_ids(node_id):
    assert check_node_id(node_id) == node_id


@pytest.mark.parametrize(
    ("node_id", "message"),
    [
        ("", "non-empty string"),
        (None, "non-empty string"),
        (7, "non-empty string"),
        (b"a", "non-empty string"),
        ("a" * (NODE_ID_MAX + 1), f"longer than {NODE_ID_MAX} characters"),
        ("-a", "must start with a letter or digit"),
        (".a", "must start with a letter or digit"),
        ("a b", "may hold only letters"),
        ("a/b", "may hold only letters"),
        ("a:1", "may hold only letters"),
        ("é", "may hold only letters"),
        ("a\n", "may hold only letters"),
    ],
)
def test_invalid_node_ids(node_id, message):
    with pytest.raises(ValidationError, match=message):
        check_node_id(node_id)


@given(node_ids)
def test_generated_node_ids_are_valid(node_id):
    assert check_node_id(node_id) == node_id


# -- topics --------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "topic", ["a", "map", "pois", "tiles.v2", "robot_status-1", "x" * TOPIC_MAX]
)
def test_valid_topics(topic):
    assert check_topic(topic) == topic


@pytest.mark.parametrize(
    ("topic", "message"),
    [
        ("", "non-empty string"),
        (None, "non-empty string"),
        ("t" * (TOPIC_MAX + 1), f"longer than {TOPIC_MAX} characters"),
        ("Map", "lower-case letters"),
        ("1map", "must start with a letter"),
        ("_map", "must start with a letter"),
        ("ma p", "lower-case letters"),
        ("map/x", "lower-case letters"),
    ],
)
def test_invalid_topics(topic, message):
    with pytest.raises(ValidationError, match=message):
        check_topic(topic)


@given(topics)
def test_generated_topics_are_valid(topic):
    assert check_topic(topic) == topic


# -- keys and prefixes ---------------------------------------------------------------------


@pytest.mark.parametrize(
    "key",
    [
        "/a",
        "/nodes/o1/location",
        "/x/y.z/a_b/c-d/e:f/g@h/i+j/k=l/m~n",
        "/" + "/".join("s" * KEY_DEPTH_MAX),
        "/" + "k" * (KEY_MAX - 1),
    ],
)
def test_valid_keys(key):
    assert check_key(key) == key


@pytest.mark.parametrize(
    ("key", "message"),
    [
        (None, "key must be a string, got NoneType"),
        (5, "key must be a string, got int"),
        ("", "must start with '/'"),
        ("/", "name at least one segment"),
        ("a/b", "must start with '/'"),
        ("/a/", "empty segment"),
        ("/a//b", "empty segment"),
        ("/a b", "may hold only letters, digits"),
        ("/a/é", "may hold only letters, digits"),
        ("/a\n", "may hold only letters, digits"),
        ("/" + "/".join("s" * (KEY_DEPTH_MAX + 1)), f"deeper than {KEY_DEPTH_MAX} segments"),
        ("/" + "k" * KEY_MAX, f"longer than {KEY_MAX} characters"),
    ],
)
def test_invalid_keys(key, message):
    with pytest.raises(ValidationError, match=message):
        check_key(key)


@given(keys | deep_keys)
def test_generated_keys_are_valid(key):
    assert check_key(key) == key


@pytest.mark.parametrize(
    ("prefix", "expected"),
    [("/", "/"), ("/a", "/a"), ("/a/", "/a"), ("/a/b", "/a/b"), ("/a/b/", "/a/b")],
)
def test_valid_prefixes(prefix, expected):
    assert check_prefix(prefix) == expected


@pytest.mark.parametrize("prefix", ["", "a", "a/", "//", "/a//", None, 3])
def test_invalid_prefixes(prefix):
    with pytest.raises(ValidationError):
        check_prefix(prefix)


@pytest.mark.parametrize(
    ("key", "prefix", "inside"),
    [
        ("/a", "/a", True),
        ("/a/b", "/a", True),
        ("/a/b/c", "/a", True),
        ("/a/b/c", "/a/b", True),
        ("/ab", "/a", False),
        ("/a-b", "/a", False),
        ("/a.b", "/a", False),
        ("/b/a", "/a", False),
        ("/a", "/a/b", False),
        ("/anything", "/", True),
    ],
)
def test_key_in_subtree(key, prefix, inside):
    assert key_in_subtree(key, prefix) is inside


@given(keys, keys)
def test_key_in_subtree_matches_segments(key, prefix):
    """A key lies in a subtree exactly when the prefix's segments begin the key's segments."""
    key_segments, prefix_segments = key.split("/")[1:], prefix.split("/")[1:]
    expected = key_segments[: len(prefix_segments)] == prefix_segments
    assert key_in_subtree(key, prefix) is expected
    assert key_in_subtree(key, "/")
    assert key_in_subtree(key, key)


# -- values --------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "value",
    [
        {},
        {"x": None, "b": True, "i": -(2**63), "u": 2**64 - 1, "f": 1.5, "s": "é", "raw": b"\0\xff"},
        {"image": b"\x89PNG" * 100, "meta": {"w": 10, "h": 10}},
        {"list": [1, "two", [3, [4, {"five": b"5"}]]], "empty": [], "obj": {}},
        {"f" * FIELD_NAME_MAX: 1},
        {"": 0},
        nested(VALUE_DEPTH_MAX),
    ],
)
def test_valid_values(value):
    assert check_value(value) is value


@given(values)
def test_generated_values_are_valid(value):
    assert check_value(value) is value


@pytest.mark.parametrize(
    ("value", "message"),
    [
        (None, r"must be a JSON object \(dict\), got NoneType"),
        ([1, 2], r"must be a JSON object \(dict\), got list"),
        ("text", r"must be a JSON object \(dict\), got str"),
        ({"x": float("nan")}, r"value\.x = nan is not a finite number"),
        ({"x": float("inf")}, "not a finite number"),
        ({"x": [1, float("-inf")]}, r"value\.x\[1\] = -inf is not a finite number"),
        ({1: "a"}, "non-string field name 1"),
        ({"x": {b"k": 1}}, r"value\.x has a non-string field name b'k'"),
        ({"x": {1, 2}}, r"value\.x has type set"),
        ({"x": (1, 2)}, r"value\.x has type tuple"),
        ({"x": bytearray(b"a")}, "has type bytearray"),
        ({"x": object()}, "has type object"),
        ({"x": 2**64}, "does not fit in 64 bits"),
        ({"x": -(2**63) - 1}, "does not fit in 64 bits"),
        ({"f" * (FIELD_NAME_MAX + 1): 1}, f"field name longer than {FIELD_NAME_MAX}"),
        (nested(VALUE_DEPTH_MAX + 1), f"nested deeper than {VALUE_DEPTH_MAX} levels"),
        ({"x": "\ud800"}, r"value\.x is not valid Unicode text"),
        ({"\udfff": 1}, "not valid Unicode text"),
    ],
)
def test_invalid_values(value, message):
    with pytest.raises(ValidationError, match=message):
        check_value(value)


def test_very_deep_nesting_is_rejected_without_recursion_error():
    value: dict = {}
    for _ in range(10_000):
        value = {"x": value}
    with pytest.raises(ValidationError, match="nested deeper"):
        check_value(value)


@given(st.integers(0, VALUE_DEPTH_MAX + 5), st.sampled_from([1, None, "s", b"b", [], {}]))
def test_depth_limit_is_exact(depth, leaf):
    value = nested(max(depth, 1), leaf)
    if max(depth, 1) <= VALUE_DEPTH_MAX:
        assert check_value(value) is value
    else:
        with pytest.raises(ValidationError, match="nested deeper"):
            check_value(value)


# -- sizes ---------------------------------------------------------------------------------


def test_size_within_limit_passes():
    check_size(4 * MiB, 4 * MiB, "value of /a")
    check_size(0, 0, "value of /a")


def test_size_over_limit_names_the_limit():
    with pytest.raises(
        LimitError,
        match=r"value of /a is 5242880 bytes \(5\.0 MiB\), over the limit of 4194304 bytes",
    ):
        check_size(5 * MiB, 4 * MiB, "value of /a")


def test_limit_error_is_a_validation_error():
    with pytest.raises(ValidationError):
        check_size(2, 1, "it")


@pytest.mark.parametrize(
    ("size", "text"),
    [
        (0, "0 B"),
        (512, "512 B"),
        (1023, "1023 B"),
        (1024, "1.0 KiB"),
        (3277, "3.2 KiB"),
        (MiB, "1.0 MiB"),
        (4 * MiB, "4.0 MiB"),
    ],
)
def test_format_bytes(size, text):
    assert format_bytes(size) == text


_anything = st.recursive(
    st.none()
    | st.booleans()
    | st.integers(min_value=-(2**70), max_value=2**70)
    | st.floats()
    | st.text()
    | st.binary()
    | st.sets(st.integers(), max_size=2)
    | st.tuples(st.integers()),
    lambda inner: (
        st.lists(inner, max_size=3)
        | st.dictionaries(st.text(max_size=3) | st.integers(), inner, max_size=3)
    ),
    max_leaves=12,
)


@given(st.dictionaries(st.text(max_size=3), _anything, max_size=4))
def test_the_fast_check_never_accepts_what_the_full_check_refuses(value):
    from wmds.core.ids import _check_item, _plainly_valid

    if _plainly_valid(value, 0):
        _check_item(value, "value", 0)  # must not raise


def test_origins_are_node_ids_and_their_epochs() -> None:
    from wmds.core.ids import NODE_ID_MAX, ORIGIN_MAX, check_origin, origin_of

    longest = "n" * NODE_ID_MAX
    assert origin_of("a-1f2e3d", 0) == "a-1f2e3d"
    assert origin_of("a-1f2e3d", 7) == "a-1f2e3d.7"
    assert check_origin(origin_of(longest, 2**30 - 1)) == f"{longest}.{2**30 - 1}"
    assert len(origin_of(longest, 2**30 - 1)) <= ORIGIN_MAX
    for bad in (longest + "n", longest + ".x", longest + ".", "." + longest + ".1", longest + ".१"):
        with pytest.raises(ValidationError):
            check_origin(bad)
    for bad_epoch in (-1, 2**30):
        with pytest.raises(ValidationError):
            origin_of("a", bad_epoch)
