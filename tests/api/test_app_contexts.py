"""Causal contexts over the REST API (issue 11): the `WM-Context` header and `context` field of
reads, writes that carry them (no silent lost update), their refusals, and watch events.

Request-level tests go through `httpx.ASGITransport` over a real node (`client`); the watch
goes through uvicorn on 127.0.0.1 (`served`).
"""

from __future__ import annotations

import asyncio
import json
from typing import Any

import httpx
import pytest

from tests.api.conftest import AUTH
from tests.api.test_app import ITEM, assert_error
from wmds.aio import Node
from wmds.api import RestServer
from wmds.api.context_token import HEADER, TOKEN_MAX, context_token, parse_context_token
from wmds.core.dot import Dot
from wmds.core.vclock import VersionVector

EMPTY = context_token("team", "/k", VersionVector())


def values(item: dict[str, Any]) -> list[Any]:
    """The values of an answer's siblings, sorted (tombstones as None, last)."""
    return sorted((s["value"] for s in item["siblings"]), key=lambda v: (v is None, json.dumps(v)))


def answer(response: httpx.Response) -> dict[str, Any]:
    """A 200 answer whose `WM-Context` header is its body's `context`."""
    assert response.status_code == 200, response.text
    item: dict[str, Any] = response.json()
    assert isinstance(item["context"], str) and item["context"]
    assert response.headers[HEADER] == item["context"]
    return item


def held(node: Node, key: str) -> list[Any]:
    entry = node.topic("team").get(key)
    return [] if entry is None else [version.value for version in entry.versions]


async def test_a_read_gives_its_context_as_header_and_body(
    client: httpx.AsyncClient, node: Node
) -> None:
    await client.put(f"{ITEM}/k", json={"v": 1})
    item = answer(await client.get(f"{ITEM}/k"))
    assert item["written"] is None
    entry = node.topic("team").get("/k")
    assert entry is not None
    assert parse_context_token("team", "/k", item["context"]) == entry.context
    assert item["context"] != EMPTY


async def test_a_write_with_a_stale_context_keeps_the_version_written_meanwhile(
    client: httpx.AsyncClient, node: Node
) -> None:
    await client.put(f"{ITEM}/k", json={"v": 1})
    stale = (await client.get(f"{ITEM}/k")).headers[HEADER]
    await client.put(f"{ITEM}/k", json={"v": 2})  # another client, blind, meanwhile

    item = answer(await client.put(f"{ITEM}/k", json={"v": 3}, headers={HEADER: stale}))
    assert values(item) == [{"v": 2}, {"v": 3}]
    mine = next(s for s in item["siblings"] if s["value"] == {"v": 3})
    assert item["written"] == mine["dot"] == f"{node.node_id}:3"
    assert sorted(held(node, "/k"), key=json.dumps) == [{"v": 2}, {"v": 3}]

    # A write with the context of a read of both supersedes both.
    both = answer(await client.get(f"{ITEM}/k"))
    assert len(both["siblings"]) == 2
    resolved = answer(
        await client.put(f"{ITEM}/k", json={"v": 4}, headers={HEADER: both["context"]})
    )
    assert values(resolved) == [{"v": 4}] and resolved["written"] == resolved["dot"]
    assert held(node, "/k") == [{"v": 4}]


async def test_a_write_with_a_current_context_supersedes_like_a_blind_one(
    client: httpx.AsyncClient, node: Node
) -> None:
    first = answer(await client.put(f"{ITEM}/k", json={"v": 1}))
    second = answer(
        await client.put(f"{ITEM}/k", json={"v": 2}, headers={HEADER: first["context"]})
    )
    assert values(second) == [{"v": 2}]
    assert held(node, "/k") == [{"v": 2}]


def _foreign(node: Node) -> str:
    return context_token("team", "/other", VersionVector())


def _never_made(node: Node) -> str:
    return context_token("team", "/k", VersionVector({node.node_id: 99}))


def _other_topic(node: Node) -> str:
    return context_token("pois", "/k", VersionVector())


BAD_TOKENS = [
    pytest.param(lambda node: "not a token!", "not a context token", id="garbage"),
    pytest.param(lambda node: "", "is empty", id="empty"),
    pytest.param(lambda node: "A" * (TOKEN_MAX + 1), "longer than", id="too-long"),
    pytest.param(lambda node: EMPTY[:-3], "not a", id="truncated"),
    pytest.param(_foreign, "read from another item, not /k of topic 'team'", id="other-key"),
    pytest.param(_other_topic, "read from another item", id="other-topic"),
    pytest.param(_never_made, "which this node never made", id="never-made"),
]


@pytest.mark.parametrize(("make", "fragment"), BAD_TOKENS)
@pytest.mark.parametrize("method", ["PUT", "DELETE"])
async def test_a_bad_context_is_a_400_and_writes_nothing(
    client: httpx.AsyncClient, node: Node, method: str, make: Any, fragment: str
) -> None:
    await client.put(f"{ITEM}/k", json={"v": 1})
    before = node.topic("team").get("/k")
    token = make(node)
    body = {"json": {"v": 2}} if method == "PUT" else {}
    response = await client.request(method, f"{ITEM}/k", headers={HEADER: token}, **body)
    assert_error(response, 400, fragment)
    assert "\n" not in response.json()["error"]
    assert node.topic("team").get("/k") == before
    # Nor is any other key written (a token of another key is refused, not redirected).
    assert node.topic("team").keys() == ["/k"]
    assert (await client.put(f"{ITEM}/k", json={"v": 3})).json()["dot"] == f"{node.node_id}:2"


async def test_a_delete_with_a_stale_context_keeps_the_concurrent_version_live(
    client: httpx.AsyncClient, node: Node
) -> None:
    await client.put(f"{ITEM}/k", json={"v": 1})
    stale = (await client.get(f"{ITEM}/k")).headers[HEADER]
    await client.put(f"{ITEM}/k", json={"v": 2})  # meanwhile

    item = answer(await client.delete(f"{ITEM}/k", headers={HEADER: stale}))
    assert values(item) == [{"v": 2}, None]
    tombstone = next(s for s in item["siblings"] if s["tombstone"])
    assert item["written"] == tombstone["dot"]
    live = answer(await client.get(f"{ITEM}/k"))  # the key is not deleted: v2 stands
    assert values(live) == [{"v": 2}, None]
    assert node.topic("team").keys() == ["/k"]

    gone = answer(await client.delete(f"{ITEM}/k", headers={HEADER: live["context"]}))
    assert values(gone) == [None] and gone["tombstone"] is True
    assert_error(await client.get(f"{ITEM}/k"), 404)


async def test_a_delete_with_a_context_writes_a_tombstone_for_a_key_not_held(
    client: httpx.AsyncClient, node: Node
) -> None:
    assert_error(await client.delete(f"{ITEM}/absent"), 404)  # blind: nothing to delete
    absent = await client.get(f"{ITEM}/absent")
    item = answer(await client.delete(f"{ITEM}/absent", headers={HEADER: absent.headers[HEADER]}))
    assert item["tombstone"] is True and item["written"] == f"{node.node_id}:1"
    entry = node.topic("team").get("/absent")
    assert entry is not None and entry.deleted


async def test_a_404_carries_a_context_that_keeps_a_version_created_concurrently(
    client: httpx.AsyncClient, node: Node
) -> None:
    missing = await client.get(f"{ITEM}/fresh")
    assert_error(missing, 404, "not held")
    token = missing.headers[HEADER]
    assert parse_context_token("team", "/fresh", token) == VersionVector()
    await client.put(f"{ITEM}/fresh", json={"by": "other"})  # created meanwhile

    item = answer(await client.put(f"{ITEM}/fresh", json={"by": "me"}, headers={HEADER: token}))
    assert values(item) == [{"by": "me"}, {"by": "other"}]
    # Blind instead, the same write would have replaced the other one.
    assert values(answer(await client.put(f"{ITEM}/fresh", json={"by": "me"}))) == [{"by": "me"}]


async def test_the_404_of_a_deleted_key_carries_the_context_of_its_tombstone(
    client: httpx.AsyncClient, node: Node
) -> None:
    await client.put(f"{ITEM}/k", json={"v": 1})
    await client.delete(f"{ITEM}/k")
    missing = await client.get(f"{ITEM}/k")
    assert_error(missing, 404)
    context = parse_context_token("team", "/k", missing.headers[HEADER])
    assert context.covers(Dot(node.node_id, 2))  # the tombstone
    item = answer(
        await client.put(f"{ITEM}/k", json={"v": 2}, headers={HEADER: missing.headers[HEADER]})
    )
    assert values(item) == [{"v": 2}]  # the tombstone is superseded, not kept beside it


async def test_a_topic_not_held_is_still_a_404_or_409(client: httpx.AsyncClient) -> None:
    other = context_token("other", "/k", VersionVector())
    assert_error(await client.get("/api/v1/topics/other/items/k"), 404, "not subscribed")
    put = await client.put("/api/v1/topics/other/items/k", json={}, headers={HEADER: other})
    assert_error(put, 409, "subscribed")
    delete = await client.delete("/api/v1/topics/other/items/k", headers={HEADER: other})
    assert_error(delete, 404, "not subscribed")


async def test_the_schema_describes_the_header(client: httpx.AsyncClient) -> None:
    schema = (await client.get("/openapi.json")).json()
    item = schema["paths"]["/api/v1/topics/{topic}/items/{key}"]
    for method in ("put", "delete"):
        header = next(p for p in item[method]["parameters"] if p["name"] == HEADER)
        assert header["in"] == "header" and header["required"] is False
        assert header["schema"]["type"] == "string"
        assert "400" in item[method]["responses"]
    for method in ("get", "put", "delete"):
        assert item[method]["responses"]["200"]["headers"][HEADER]["required"] is True
    assert item["get"]["responses"]["404"]["headers"][HEADER]["required"] is False
    assert "context" in schema["components"]["schemas"]["ItemBody"]["required"]
    assert "written" in schema["components"]["schemas"]["ItemBody"]["properties"]
    assert "context" in schema["components"]["schemas"]["WatchEvent"]["required"]
    assert "WM-Context" in schema["info"]["description"]


# -- the watch stream ------------------------------------------------------------------------


async def test_watch_events_carry_the_context_of_what_they_show(
    served: RestServer, node: Node
) -> None:
    events: asyncio.Queue[dict[str, Any]] = asyncio.Queue()

    async def read(response: httpx.Response) -> None:
        async for line in response.aiter_lines():
            if line.startswith("data: "):
                await events.put(json.loads(line[len("data: ") :]))

    async with (
        httpx.AsyncClient(base_url=served.url, timeout=5, headers=AUTH) as http,
        http.stream("GET", "/api/v1/topics/team/watch", params={"prefix": "/w"}) as stream,
    ):
        reader = asyncio.ensure_future(read(stream))
        try:
            first = node.topic("team").put("/w/a", {"v": 1})
            event = await asyncio.wait_for(events.get(), 5)
            assert event["key"] == "/w/a" and event["dot"] == f"{first.dot[0]}:{first.dot[1]}"
            context = parse_context_token("team", "/w/a", event["context"])
            assert context.covers(first.dot)
            node.topic("team").put("/w/a", {"v": 2})  # meanwhile: the event did not show it
            await asyncio.wait_for(events.get(), 5)

            stale = event["context"]
            kept = answer(await http.put(f"{ITEM}/w/a", json={"v": 3}, headers={HEADER: stale}))
            assert values(kept) == [{"v": 2}, {"v": 3}]
            conflict = await asyncio.wait_for(events.get(), 5)
            assert len(conflict["siblings"]) == 2
            resolved = await http.put(
                f"{ITEM}/w/a", json={"v": 4}, headers={HEADER: conflict["context"]}
            )
            assert values(answer(resolved)) == [{"v": 4}]
        finally:
            reader.cancel()
