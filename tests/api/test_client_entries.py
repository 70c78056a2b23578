"""`RestTopic.put_entry` and `delete_entry`: a write through the REST API also answers the
item as a `get` right after it would read it (every sibling, and the context of that read),
which is how the console's read model learns its own writes without a second request; and
`RestStore.blocking`, which tells a caller to keep its calls off an event loop. Against a real
`wmds run` process (the module's node of `tests.api.test_client`)."""

from __future__ import annotations

from tests.api.test_client import node_dir, store  # noqa: F401 - the fixtures
from wmds.api.client import RestStore
from wmds.core.vclock import Ordering


def test_a_write_answers_the_item_as_a_read_after_it(store: RestStore) -> None:  # noqa: F811
    topic = store.topic("team")
    record, entry = topic.put_entry("/entries/a", {"v": 1})
    read = topic.get("/entries/a")
    assert entry is not None and read is not None
    assert entry.versions == read.versions == (record,) and entry.context == read.context
    newer, after = topic.put_entry("/entries/a", {"v": 2}, entry.context)
    assert after is not None and after.versions == (newer,)
    assert after.context.compare(entry.context) is Ordering.AFTER
    # over the first read's context: the version written meanwhile stays, both answered
    concurrent, both = topic.put_entry("/entries/a", {"v": 3}, entry.context)
    assert both is not None and {v.dot for v in both.versions} == {newer.dot, concurrent.dot}
    assert topic.put("/entries/a", {"v": 4}).value == {"v": 4}  # `put` is `put_entry`'s record


def test_a_delete_answers_the_tombstone_and_nothing_when_nothing_was_written(
    store: RestStore,  # noqa: F811
) -> None:
    topic = store.topic("team")
    topic.put("/entries/b", {"v": 1})
    record, entry = topic.delete_entry("/entries/b")
    assert record is not None and record.tombstone
    assert entry is not None and entry.deleted and record in entry.versions
    assert topic.delete_entry("/entries/never") == (None, None)
    assert topic.delete("/entries/never") is None


def test_a_large_value_is_not_echoed_so_no_entry_is_answered(store: RestStore) -> None:  # noqa: F811
    value = {"image": b"\x01" * (200 * 1024)}
    record, entry = store.topic("team").put_entry("/entries/large", value)
    assert record.value == value and entry is None  # the watch brings it, completed


def test_a_rest_store_says_its_calls_block(store: RestStore) -> None:  # noqa: F811
    assert store.blocking is True and RestStore.blocking is True
