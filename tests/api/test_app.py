"""The REST API over real nodes: every route, bytes, errors, siblings, and the SSE watch.

Request-level tests go through `httpx.ASGITransport` in the test's loop; the watch stream and
the server's own behaviour go through uvicorn on 127.0.0.1 (`served`). Replication between
nodes is real: multicast on 127.0.0.1, a private group and port per test.
"""

from __future__ import annotations

import asyncio
import json
import socket
from collections.abc import AsyncIterator
from typing import Any

import httpx
import pytest

from tests.api.conftest import AUTH, TOKEN, MakeNode
from tests.helpers import eventually
from wmds.aio import Node
from wmds.api import RestError, RestServer, create_app

API = "/api/v1"
ITEM = f"{API}/topics/team/items"


def assert_error(response: httpx.Response, status: int, *fragments: str) -> None:
    assert response.status_code == status, response.text
    body = response.json()
    assert list(body) == ["error"] and isinstance(body["error"], str) and body["error"]
    for fragment in fragments:
        assert fragment in body["error"]


# -- node, topics, subscriptions -----------------------------------------------------------


async def test_node_info(client: httpx.AsyncClient, node: Node) -> None:
    response = await client.get(f"{API}/node")
    assert response.status_code == 200
    info = response.json()
    assert info["id"] == node.node_id
    assert info["name"] == "alpha"
    host, port = node.unicast_address
    assert info["address"] == f"{host}:{port}"
    assert info["insecure"] is True
    assert "INSECURE" in info["security"]
    assert info["topics"] == ["pois", "team"]
    assert info["subscribe_all"] is False
    assert info["peers"] == []
    assert info["counters"]["datagrams_sent"] >= 0
    assert isinstance(info["counters"]["dropped"], dict)


async def test_node_info_lists_peers_with_their_sync_state(
    client: httpx.AsyncClient, node: Node, make_node: MakeNode
) -> None:
    bravo = await make_node("bravo", role="mapper", topics=frozenset({"team"}))
    await eventually(lambda: node.peers(), what="alpha hears bravo")
    peers = (await client.get(f"{API}/node")).json()["peers"]
    assert [peer["id"] for peer in peers] == [bravo.node_id]
    peer = peers[0]
    assert peer["name"] == "bravo" and peer["role"] == "mapper"
    host, port = peer["address"].split(":")
    assert host == "127.0.0.1" and int(port) > 0
    assert peer["last_heard_s"] >= 0
    assert set(peer["sync"]) == {"team"}
    assert set(peer["sync"]["team"]) == {"caught_up", "behind"}


async def test_topics_and_subscriptions(client: httpx.AsyncClient, node: Node) -> None:
    assert (await client.get(f"{API}/topics")).json() == {
        "topics": ["pois", "team"],
        "subscribe_all": False,
    }
    response = await client.post(f"{API}/subscriptions", json={"topic": "alerts"})
    assert response.status_code == 200
    assert response.json()["topics"] == ["alerts", "pois", "team"]
    assert "alerts" in node.topics
    put = await client.put(f"{API}/topics/alerts/items/a1", json={"level": 3})
    assert put.status_code == 200

    response = await client.delete(f"{API}/subscriptions/alerts")
    assert response.status_code == 200
    assert response.json()["topics"] == ["pois", "team"]
    assert_error(await client.delete(f"{API}/subscriptions/alerts"), 404, "not subscribed")
    assert_error(await client.post(f"{API}/subscriptions", json={"topic": "Bad"}), 422, "'Bad'")
    assert_error(await client.post(f"{API}/subscriptions", json={}), 422, "'topic' is missing")
    assert_error(await client.delete(f"{API}/subscriptions/UPPER"), 422, "lower-case")


# -- items -----------------------------------------------------------------------------------


async def test_put_get_keys_delete(client: httpx.AsyncClient, node: Node) -> None:
    value = {"x": 1.5, "y": -2, "label": "door", "tags": ["a", None, True]}
    response = await client.put(f"{ITEM}/nodes/o1/location", json=value)
    assert response.status_code == 200
    item = response.json()
    dot = f"{node.node_id}:1"
    # the development mode: the node's own name and role, not verified by any certificate
    writer = {"id": node.node_id, "name": node.name, "role": node.role, "verified": False}
    context = item.pop("context")
    assert isinstance(context, str) and context
    assert item == {
        "topic": "team",
        "key": "/nodes/o1/location",
        "value": value,
        "dot": dot,
        "tombstone": False,
        "writer": writer,
        "siblings": [{"value": value, "dot": dot, "tombstone": False, "writer": writer}],
        "value_omitted": False,
        "written": dot,
    }
    got = (await client.get(f"{ITEM}/nodes/o1/location")).json()
    assert got == {**item, "context": context, "written": None}
    entry = node.topic("team").get("/nodes/o1/location")
    assert entry is not None and entry.value == value

    await client.put(f"{ITEM}/nodes/o2/location", json={"x": 0})
    await client.put(f"{ITEM}/pois/p1", json={"label": "stairs"})
    keys = await client.get(f"{API}/topics/team/keys")
    assert keys.json() == {"keys": ["/nodes/o1/location", "/nodes/o2/location", "/pois/p1"]}
    nodes = await client.get(f"{API}/topics/team/keys", params={"prefix": "/nodes"})
    assert nodes.json() == {"keys": ["/nodes/o1/location", "/nodes/o2/location"]}
    slash = await client.get(f"{API}/topics/team/keys", params={"prefix": "/nodes/"})
    assert slash.json() == nodes.json()

    deleted = await client.delete(f"{ITEM}/nodes/o1/location")
    assert deleted.status_code == 200
    assert deleted.json()["tombstone"] is True and deleted.json()["value"] is None
    assert deleted.json()["written"] == deleted.json()["dot"] == f"{node.node_id}:4"
    assert_error(await client.get(f"{ITEM}/nodes/o1/location"), 404, "/nodes/o1/location")
    assert_error(await client.delete(f"{ITEM}/nodes/o1/location"), 404)
    keys = await client.get(f"{API}/topics/team/keys", params={"prefix": "/nodes"})
    assert keys.json() == {"keys": ["/nodes/o2/location"]}


async def test_a_write_answer_leaves_a_large_value_out(
    client: httpx.AsyncClient, node: Node
) -> None:
    big = {"raw": {"$bytes": "A" * (100 * 1024)}, "n": 1}
    put = (await client.put(f"{ITEM}/big", json=big)).json()
    assert put["value_omitted"] is True and put["value"] is None
    assert put["siblings"] == [
        {"value": None, "dot": put["dot"], "tombstone": False, "writer": put["writer"]}
    ]
    assert put["written"] == put["dot"] and put["context"]
    got = (await client.get(f"{ITEM}/big")).json()  # a read has it all
    assert got["value"] == big and got["value_omitted"] is False
    small = (await client.put(f"{ITEM}/small", json={"n": 2})).json()
    assert small["value"] == {"n": 2} and small["value_omitted"] is False


async def test_dot_segments_are_addressable_percent_encoded(client: httpx.AsyncClient) -> None:
    response = await client.put(f"{ITEM}/a/%2E%2E/b/%2E", json={"v": 1})
    assert response.status_code == 200, response.text
    assert response.json()["key"] == "/a/../b/."
    assert (await client.get(f"{ITEM}/a/%2E%2E/b/%2E")).json()["value"] == {"v": 1}


async def test_a_write_supersedes_the_previous_one(client: httpx.AsyncClient, node: Node) -> None:
    await client.put(f"{ITEM}/k", json={"v": 1})
    item = (await client.put(f"{ITEM}/k", json={"v": 2})).json()
    assert item["value"] == {"v": 2}
    assert item["dot"] == f"{node.node_id}:2"
    assert len(item["siblings"]) == 1


async def test_bytes_travel_as_base64(client: httpx.AsyncClient, node: Node) -> None:
    body = {"jpeg": {"$bytes": "/9j/4AAQ"}, "parts": [{"$bytes": ""}, {"n": 1}]}
    response = await client.put(f"{ITEM}/snapshots/s1", json=body)
    assert response.status_code == 200
    assert response.json()["value"] == body
    entry = node.topic("team").get("/snapshots/s1")
    assert entry is not None
    assert entry.value == {"jpeg": b"\xff\xd8\xff\xe0\x00\x10", "parts": [b"", {"n": 1}]}

    node.topic("team").put("/snapshots/s2", {"raw": b"\x00\x01\x02"})
    item = (await client.get(f"{ITEM}/snapshots/s2")).json()
    assert item["value"] == {"raw": {"$bytes": "AAEC"}}
    assert item["siblings"][0]["value"] == {"raw": {"$bytes": "AAEC"}}


@pytest.mark.parametrize(
    ("body", "fragment"),
    [
        ({"b": {"$bytes": 7}}, "must be a base64 string"),
        ({"b": {"$bytes": "***"}}, "not valid base64"),
        ({"b": {"$bytes": "AA==", "extra": 1}}, "other fields"),
    ],
)
async def test_malformed_bytes_are_422(
    client: httpx.AsyncClient, body: dict[str, Any], fragment: str
) -> None:
    assert_error(await client.put(f"{ITEM}/b", json=body), 422, fragment)


async def test_siblings_of_concurrent_writes(
    client: httpx.AsyncClient, node: Node, make_node: MakeNode
) -> None:
    bravo = await make_node("bravo", topics=frozenset({"team"}))
    # In one loop turn: neither write has seen the other, so they are concurrent.
    node.topic("team").put("/door", {"open": True})
    bravo.topic("team").put("/door", {"open": False})

    def both_held() -> bool:
        entry = node.topic("team").get("/door")
        return entry is not None and len(entry.versions) == 2

    await eventually(both_held, what="alpha holds both versions")
    item = (await client.get(f"{ITEM}/door")).json()
    siblings = item["siblings"]
    assert {s["dot"] for s in siblings} == {f"{node.node_id}:1", f"{bravo.node_id}:1"}
    assert {json.dumps(s["value"]) for s in siblings} == {
        '{"open": true}',
        '{"open": false}',
    }
    assert item["dot"] == siblings[0]["dot"] and item["value"] == siblings[0]["value"]

    resolved = (await client.put(f"{ITEM}/door", json={"open": True})).json()
    assert len(resolved["siblings"]) == 1


# -- errors ----------------------------------------------------------------------------------


async def test_bad_bodies(client: httpx.AsyncClient) -> None:
    json_headers = {"content-type": "application/json"}
    assert_error(await client.put(f"{ITEM}/a", json=[1, 2]), 422, "must be a JSON object")
    assert_error(await client.put(f"{ITEM}/a", json="text"), 422, "must be a JSON object")
    assert_error(
        await client.put(f"{ITEM}/a", content=b"{oops", headers=json_headers),
        422,
        "not valid JSON",
    )
    assert_error(
        await client.put(f"{ITEM}/a", content=b"\xff\xfe", headers=json_headers), 422, "JSON"
    )
    assert_error(await client.put(f"{ITEM}/a"), 422, "missing")
    assert_error(
        await client.put(f"{ITEM}/a", content=b'{"x": NaN}', headers=json_headers),
        422,
        "finite",
    )
    assert_error(await client.put(f"{ITEM}/a", json={"x": 2**64}), 422, "64 bits")
    deep: dict[str, Any] = {}
    for _ in range(40):
        deep = {"d": deep}
    assert_error(await client.put(f"{ITEM}/a", json=deep), 422, "deeper")


@pytest.mark.parametrize(
    ("body", "fragments"),
    [
        (b'{"x": 1e400}', ("1e400", "beyond the range of a 64-bit float")),
        (b'{"x": -1e400}', ("-1e400", "beyond the range")),
        (b'{"x": 1' + b"0" * 400 + b'.5}', ("403 characters", "beyond the range")),
        (b'{"x": ' + b"9" * 5000 + b"}", ("integer too long", "64 bits")),
        (b'{"x": -' + b"9" * 5000 + b"}", ("integer too long",)),
        (b'{"x": ' + b"[" * 100_000 + b"]" * 100_000 + b"}", ("nested too deep", "32 levels")),
        (b'{"a":' * 50_000 + b"1" + b"}" * 50_000, ("nested too deep",)),
        (b'{"x": Infinity}', ("Infinity", "finite")),
        (b'{"x": 18446744073709551616}', ("does not fit in 64 bits",)),
    ],
    ids=["1e400", "-1e400", "long-float", "5000-digits", "-5000-digits", "deep-lists",
         "deep-objects", "Infinity", "2**64"],
)  # fmt: skip
async def test_bodies_too_deep_or_with_huge_numbers_are_a_clear_422(
    client: httpx.AsyncClient, node: Node, body: bytes, fragments: tuple[str, ...]
) -> None:
    headers = {"content-type": "application/json"}
    response = await client.put(f"{ITEM}/huge", content=body, headers=headers)
    assert_error(response, 422, *fragments)
    assert "\n" not in response.json()["error"] and len(response.json()["error"]) < 200
    assert node.topic("team").get("/huge") is None
    # The same in a subscription's body (where a large but valid integer is no error).
    if body.startswith(b'{"x"') and "does not fit" not in fragments[0]:
        sub = body.replace(b'{"x"', b'{"topic": "t", "x"', 1)
        response = await client.post(f"{API}/subscriptions", content=sub, headers=headers)
        assert response.status_code == 422, response.text


async def test_bad_keys_topics_and_prefixes(client: httpx.AsyncClient) -> None:
    assert_error(await client.put(f"{ITEM}/a//b", json={}), 422, "empty segment")
    assert_error(await client.put(f"{ITEM}/a/b/", json={}), 422, "empty segment")
    assert_error(await client.get(f"{ITEM}/"), 422, "at least one segment")
    assert_error(await client.get(f"{ITEM}/a%20b"), 422, "may hold only")
    assert_error(await client.get(f"{ITEM}/" + "/".join("s" * 17)), 422, "deeper")
    assert_error(await client.get(f"{ITEM}/" + "k" * 300), 422, "longer than 256")
    assert_error(await client.get(f"{API}/topics/Team/items/a"), 422, "lower-case")
    assert_error(await client.get(f"{API}/topics/{'t' * 40}/keys"), 422)
    bad_prefix = await client.get(f"{API}/topics/team/keys", params={"prefix": "nodes"})
    assert_error(bad_prefix, 422, "must start with '/'")


async def test_oversize_values_are_413(node: Node) -> None:
    transport = httpx.ASGITransport(app=create_app(node, token=TOKEN, body_limit=8 * 1024 * 1024))
    async with httpx.AsyncClient(
        transport=transport, base_url="http://wmds.test", headers=AUTH
    ) as client:
        big = {"s": "x" * (4 * 1024 * 1024 + 100)}
        assert_error(await client.put(f"{ITEM}/big", json=big), 413, "over the limit", "4.0 MiB")
        bigger = {"s": "x" * (9 * 1024 * 1024)}
        assert_error(await client.put(f"{ITEM}/big", json=bigger), 413, "larger than the limit")
    assert node.topic("team").get("/big") is None


async def test_a_streamed_body_over_the_limit_is_413(node: Node) -> None:
    transport = httpx.ASGITransport(app=create_app(node, token=TOKEN, body_limit=1000))

    async def chunks() -> AsyncIterator[bytes]:
        yield b'{"s": "'
        for _ in range(10):
            yield b"x" * 200
        yield b'"}'

    async with httpx.AsyncClient(
        transport=transport, base_url="http://wmds.test", headers=AUTH
    ) as client:
        response = await client.put(
            f"{ITEM}/big", content=chunks(), headers={"content-type": "application/json"}
        )
        assert_error(response, 413, "larger than the limit of 1000 bytes")
        small = await client.put(f"{ITEM}/small", json={"s": "x" * 100})
        assert small.status_code == 200


async def test_topics_not_subscribed(client: httpx.AsyncClient) -> None:
    assert_error(await client.get(f"{API}/topics/other/items/a"), 404, "not subscribed")
    assert_error(await client.get(f"{API}/topics/other/keys"), 404, "not subscribed")
    assert_error(await client.get(f"{API}/topics/other/watch"), 404, "not subscribed")
    assert_error(await client.delete(f"{API}/topics/other/items/a"), 404, "not subscribed")
    assert_error(await client.put(f"{API}/topics/other/items/a", json={}), 409, "subscribed")


async def test_a_node_storing_every_topic(make_node: MakeNode) -> None:
    node = await make_node("omni")  # topics=None: every topic seen
    transport = httpx.ASGITransport(app=create_app(node, token=TOKEN))
    async with httpx.AsyncClient(
        transport=transport, base_url="http://wmds.test", headers=AUTH
    ) as client:
        assert (await client.get(f"{API}/topics")).json() == {"topics": [], "subscribe_all": True}
        assert (await client.get(f"{API}/topics/fresh/keys")).json() == {"keys": []}
        assert_error(await client.get(f"{API}/topics/fresh/items/a"), 404)
        assert (await client.put(f"{API}/topics/fresh/items/a", json={"v": 1})).status_code == 200
        assert (await client.get(f"{API}/topics")).json()["topics"] == ["fresh"]


async def test_unknown_routes_and_methods(client: httpx.AsyncClient) -> None:
    assert_error(await client.get("/nowhere"), 404, "GET /nowhere")
    response = await client.patch(f"{API}/topics")
    assert_error(response, 405, "PATCH")
    assert "GET" in response.headers["allow"]


async def test_openapi_describes_every_route(client: httpx.AsyncClient) -> None:
    schema = (await client.get("/openapi.json")).json()
    paths = schema["paths"]
    assert set(paths) == {
        f"{API}/node",
        f"{API}/topics",
        f"{API}/topics/{{topic}}/keys",
        f"{API}/topics/{{topic}}/items/{{key}}",
        f"{API}/topics/{{topic}}/watch",
        f"{API}/subscriptions",
        f"{API}/subscriptions/{{topic}}",
    }
    assert set(paths[f"{API}/topics/{{topic}}/items/{{key}}"]) == {"get", "put", "delete"}
    assert "without its leading slash" in schema["info"]["description"]
    key = next(
        p
        for p in paths[f"{API}/topics/{{topic}}/items/{{key}}"]["get"]["parameters"]
        if p["name"] == "key"
    )
    assert "leading '/'" in key["description"]
    watch = paths[f"{API}/topics/{{topic}}/watch"]["get"]["responses"]["200"]
    assert "text/event-stream" in watch["content"]
    assert {"WatchEvent", "ItemBody", "ErrorBody", "NodeInfo"} <= set(
        schema["components"]["schemas"]
    )


# -- the watch stream (served on 127.0.0.1) ------------------------------------------------


async def read_events(response: httpx.Response, queue: asyncio.Queue[dict[str, Any] | str]) -> None:
    """Put each `data:` event (decoded) and each comment (as text) of an SSE stream."""
    async for line in response.aiter_lines():
        if line.startswith("data: "):
            await queue.put(json.loads(line[len("data: ") :]))
        elif line.startswith(":"):
            await queue.put(line)


async def next_event(queue: asyncio.Queue[dict[str, Any] | str]) -> dict[str, Any]:
    while True:
        item = await asyncio.wait_for(queue.get(), 5)
        if isinstance(item, dict):
            return item


async def test_watch_streams_changes_made_on_another_node(
    served: RestServer, node: Node, make_node: MakeNode
) -> None:
    bravo = await make_node("bravo", topics=frozenset({"team"}))
    queue: asyncio.Queue[dict[str, Any] | str] = asyncio.Queue()
    async with (
        httpx.AsyncClient(base_url=served.url, timeout=5, headers=AUTH) as http,
        http.stream("GET", f"{API}/topics/team/watch", params={"prefix": "/nodes"}) as response,
    ):
        assert response.status_code == 200
        assert response.headers["content-type"].startswith("text/event-stream")
        reader = asyncio.ensure_future(read_events(response, queue))
        try:
            assert await asyncio.wait_for(queue.get(), 5) == ": watching"
            bravo.topic("team").put("/elsewhere", {"ignored": True})
            bravo.topic("team").put("/nodes/b/location", {"x": 3, "raw": b"\x01"})
            event = await next_event(queue)
            context = event.pop("context")
            assert isinstance(context, str) and context
            # development mode: bravo's id, with the name its beacons announce once heard
            writer = event["writer"]
            assert writer["id"] == bravo.node_id and writer["verified"] is False
            assert writer["name"] in ("bravo", "")
            assert event == {
                "topic": "team",
                "key": "/nodes/b/location",
                "value": {"x": 3, "raw": {"$bytes": "AQ=="}},
                "value_omitted": False,
                "dot": f"{bravo.node_id}:2",
                "deleted": False,
                "writer": writer,
                "siblings": [
                    {
                        "value": {"x": 3, "raw": {"$bytes": "AQ=="}},
                        "dot": f"{bravo.node_id}:2",
                        "tombstone": False,
                        "writer": writer,
                    }
                ],
                "local": False,
            }
            node.topic("team").delete("/nodes/b/location")
            event = await next_event(queue)
            assert event["local"] is True and event["deleted"] is True
            assert event["value"] is None
            # Idle: keep-alive comments (every 0.2 s in this fixture).
            assert await asyncio.wait_for(queue.get(), 5) == ": keep-alive"
            assert len(served.app.state.streams) == 1
        finally:
            reader.cancel()
    # The client went away: the stream ends and its watch is closed.
    await eventually(lambda: not served.app.state.streams, what="the stream is closed")


async def test_watch_refuses_bad_prefixes(served: RestServer) -> None:
    async with httpx.AsyncClient(base_url=served.url, timeout=5, headers=AUTH) as http:
        response = await http.get(f"{API}/topics/team/watch", params={"prefix": "x y"})
        assert_error(response, 422)


async def test_stopping_the_server_ends_open_streams(served: RestServer) -> None:
    async with (
        httpx.AsyncClient(base_url=served.url, timeout=5, headers=AUTH) as http,
        http.stream("GET", f"{API}/topics/team/watch") as response,
    ):
        lines = response.aiter_lines()
        assert await asyncio.wait_for(anext(lines), 5) == ": watching"
        loop = asyncio.get_running_loop()
        started = loop.time()
        await served.stop()
        assert loop.time() - started < 2.0

        async def drain() -> None:
            async for _ in lines:
                pass

        await asyncio.wait_for(drain(), 5)  # the stream ended
    assert not served.running


# -- the server --------------------------------------------------------------------------------


async def test_server_picks_a_free_port_and_answers(node: Node) -> None:
    async with RestServer(create_app(node, token=TOKEN), "127.0.0.1", 0) as server:
        assert server.port > 0
        assert server.url == f"http://127.0.0.1:{server.port}"
        async with httpx.AsyncClient(base_url=server.url, headers=AUTH) as http:
            assert (await http.get(f"{API}/node")).json()["id"] == node.node_id
    assert not server.running


async def test_a_port_in_use_is_a_clear_error(node: Node) -> None:
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        server = RestServer(create_app(node, token=TOKEN), "127.0.0.1", port)
        with pytest.raises(RestError, match=f"127.0.0.1:{port}.*in use"):
            await server.start()
    with pytest.raises(RestError, match=r"in 0\.\.65535"):
        await RestServer(create_app(node, token=TOKEN), "127.0.0.1", 70000).start()
