"""No silent lost update across two real `wmds run` processes, through REST (issue 11).

A client reads an item at node A and keeps its `WM-Context`; meanwhile someone writes the same
item blind at node B, and A receives that write; then the client writes at A with its old
context. Both versions must be kept, at both nodes. A write with the context of a fresh read
of both resolves the conflict, at both nodes.
"""

from __future__ import annotations

from typing import Any

from tests.live.conftest import API, TOPIC, LiveNode, Spawn, eventually
from wmds.api.context_token import HEADER

KEY = "/pois/door"


def item_url(node: LiveNode) -> str:
    return f"{node.url}{API}/topics/{TOPIC}/items{KEY}"


def item(node: LiveNode) -> dict[str, Any] | None:
    response = node.client.get(item_url(node))
    if response.status_code == 404:
        return None
    assert response.status_code == 200, response.text
    body: dict[str, Any] = response.json()
    assert response.headers[HEADER] == body["context"]
    return body


def values(node: LiveNode) -> list[Any]:
    """The values of every version `node` holds of KEY, sorted by their text."""
    got = item(node)
    return [] if got is None else sorted((s["value"] for s in got["siblings"]), key=repr)


def put(node: LiveNode, value: dict[str, Any], context: str | None = None) -> dict[str, Any]:
    headers = {HEADER: context} if context is not None else {}
    response = node.client.put(item_url(node), json=value, headers=headers)
    assert response.status_code == 200, response.text
    body: dict[str, Any] = response.json()
    return body


def test_a_write_with_an_old_context_keeps_a_concurrent_write_on_both_nodes(
    spawn: Spawn,
) -> None:
    alpha, bravo = spawn("alpha"), spawn("bravo")
    first = {"label": "door"}
    put(alpha, first)
    eventually(lambda: values(bravo) == [first], "bravo has alpha's first write")

    read = item(alpha)  # the client's read at alpha, kept while it edits
    assert read is not None and read["value"] == first
    theirs = {"label": "door", "state": "locked"}
    put(bravo, theirs)  # meanwhile at bravo, blind: it supersedes the first write there
    eventually(lambda: values(alpha) == [theirs], "alpha has bravo's write")

    mine = {"label": "door", "state": "open"}
    answer = put(alpha, mine, read["context"])
    assert sorted((s["value"] for s in answer["siblings"]), key=repr) == [theirs, mine]
    assert answer["written"] in {s["dot"] for s in answer["siblings"] if s["value"] == mine}
    both = sorted([theirs, mine], key=repr)
    for node in (alpha, bravo):
        eventually(lambda node=node: values(node) == both, f"{node.name} keeps both versions")

    fresh = item(alpha)
    assert fresh is not None and len(fresh["siblings"]) == 2
    merged = {"label": "door", "state": "open, was locked"}
    assert len(put(alpha, merged, fresh["context"])["siblings"]) == 1
    for node in (alpha, bravo):
        eventually(lambda node=node: values(node) == [merged], f"{node.name} holds one version")
