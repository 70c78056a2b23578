"""`wmds.api.client.RestStore` against real `python -m wmds run` processes: round trips with
bytes, siblings, causal contexts (reads, writes that carry them, watch events), the SSE watch
(and its reconnection), one-line errors, and the world model services running attached to a
node.

The node processes are started like `tests.cli.test_cli` does (its `NodeProcess`), insecure,
on a private multicast group and port, REST on 127.0.0.1.
"""

from __future__ import annotations

import asyncio
import logging
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import httpx
import pytest

from tests.cli.test_cli import NodeProcess, free_port, private_net
from tests.helpers import node_auth, node_token
from wmds.api import client as rest_client
from wmds.api.client import (
    RestAuthError,
    RestNotSubscribedError,
    RestStore,
    RestStoreError,
    RestValidationError,
    RestWatch,
    parse_dot,
    writers_of,
)
from wmds.api.context_token import HEADER, context_token, parse_context_token
from wmds.api.paths import item_path
from wmds.core.dot import Dot
from wmds.core.errors import ValidationError
from wmds.core.events import KeyChanged
from wmds.core.vclock import VersionVector
from wmds.security.team_policy import Member
from wmds.services.world import WorldModel

WAIT = 10.0  # s for anything to happen across processes

Spawn = Callable[..., NodeProcess]


def _env(config_dir: Path) -> dict[str, str]:
    env = dict(os.environ)
    env["WMDS_CONFIG_DIR"] = str(config_dir)
    env.pop("WMDS_NODE", None)
    env.pop("WMDS_TEAM_KEY_FILE", None)
    env["PYTHONUNBUFFERED"] = "1"
    return env


def _start(
    started: list[NodeProcess], cwd: Path, name: str, data: str, net: list[str], rest: str
) -> NodeProcess:
    """A `wmds run` process, not yet waited for (`wait_serving()`)."""
    args = ["--name", name, "--role", "operator", "--data", data, "--insecure", *net]
    process = NodeProcess([*args, "--rest", rest], _env(cwd / "config"), cwd)
    started.append(process)
    return process


def _kill_all(started: list[NodeProcess]) -> None:
    for process in started:
        if process.proc.poll() is None:
            process.stop(signal.SIGKILL)


@pytest.fixture(scope="module")
def node_dir(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Path]:
    """One node shared by the module's tests (each test uses keys of its own): its data
    directory, where `RestStore` finds its URL and token."""
    cwd = tmp_path_factory.mktemp("rest-client")
    started: list[NodeProcess] = []
    try:
        process = _start(started, cwd, "alpha", "alpha", private_net(), "127.0.0.1:0")
        process.wait_serving()
        yield process.data
    finally:
        _kill_all(started)


@pytest.fixture
def store(node_dir: Path) -> Iterator[RestStore]:
    with RestStore(node_dir, timeout=5.0, backoff=(0.05, 0.5)) as rest:
        yield rest


@pytest.fixture
def spawn(tmp_path: Path) -> Iterator[Callable[..., NodeProcess]]:
    """``spawn(name, data, net, rest)``: a node process of this test, not yet waited for."""
    started: list[NodeProcess] = []

    def start(name: str, data: str, net: list[str], rest: str = "127.0.0.1:0") -> NodeProcess:
        return _start(started, tmp_path, name, data, net, rest)

    yield start
    _kill_all(started)


def until(check: Callable[[], bool], what: str, timeout: float = WAIT) -> None:
    deadline = time.monotonic() + timeout
    while not check():
        if time.monotonic() > deadline:
            raise AssertionError(f"{what}: not within {timeout} s")
        time.sleep(0.05)


async def next_change(watch: RestWatch, timeout: float = WAIT) -> KeyChanged:
    return await asyncio.wait_for(anext(watch), timeout)


# -- reads and writes -------------------------------------------------------------------------


def test_identity_and_node_view(store: RestStore) -> None:
    assert store.name == "alpha" and store.role == "operator"
    assert store.node_id.startswith("alpha-")
    status = store.status()
    assert status["id"] == store.node_id and status["insecure"] is True
    assert store.peers() == []
    assert isinstance(store.topics(), list)


def test_put_get_keys_delete_round_trip_with_bytes(store: RestStore) -> None:
    team = store.topic("team")
    value = {"x": 1.5, "tags": ["a", {"raw": b"\x00\x01\xff"}], "image": b"\x89PNG"}
    record = team.put("/rt/a", value)
    assert record.topic == "team" and record.key == "/rt/a"
    assert record.value == value
    assert isinstance(record.dot, Dot) and record.dot.node == store.node_id
    assert record.context == VersionVector()  # a version's own context is not exposed

    entry = team.get("/rt/a")
    assert entry is not None and entry.value == value and entry.winner.dot == record.dot
    assert entry.versions == (record,) and not entry.conflict
    assert entry.read_context is not None and entry.context.covers(record.dot)
    assert isinstance(entry.value["image"], bytes)

    team.put("/rt/b/c", {"n": 2})
    assert team.keys("/rt") == ["/rt/a", "/rt/b/c"]
    assert team.keys("/rt/b") == ["/rt/b/c"]
    everything = team.keys()
    assert "/rt/a" in everything

    second = team.put("/rt/a", {"x": 2})
    assert second.dot.counter > record.dot.counter

    tombstone = team.delete("/rt/a")
    assert tombstone is not None and tombstone.value is None and tombstone.tombstone
    assert team.get("/rt/a") is None  # deleted keys read as absent over the API
    assert team.delete("/rt/a") is None
    assert team.get("/rt/never") is None
    assert team.keys("/rt") == ["/rt/b/c"]


def test_subscribe_and_unsubscribe(store: RestStore) -> None:
    store.subscribe("extra")
    assert "extra" in store.topics()
    store.topic("extra").put("/k", {"v": 1})
    store.unsubscribe("extra")
    assert "extra" not in store.topics()


def test_siblings_of_concurrent_writes_are_visible(spawn: Spawn) -> None:
    # Two nodes on two networks write the same key; then bravo moves to alpha's network.
    net, other = private_net(), private_net()
    alpha = spawn("alpha", "a", net)
    bravo = spawn("bravo", "b", other)
    alpha.wait_serving(), bravo.wait_serving()
    with RestStore(alpha.data) as a, RestStore(bravo.data) as b:
        a.topic("team").put("/door", {"open": True, "by": b"a"})
        b.topic("team").put("/door", {"open": False, "by": b"b"})
        b_id = b.node_id
    assert bravo.stop() == 0
    spawn("bravo", "b", net).wait_serving()
    with RestStore(alpha.data) as a, RestStore(bravo.data) as b:

        def both_held() -> bool:
            entry = a.topic("team").get("/door")
            return entry is not None and len(entry.versions) == 2

        until(both_held, "alpha holds both versions")
        entry = a.topic("team").get("/door")
        assert entry is not None and entry.conflict
        assert {v.dot for v in entry.versions} == {Dot(a.node_id, 1), Dot(b_id, 1)}
        assert {v.value["by"] for v in entry.versions if v.value} == {b"a", b"b"}
        assert entry.value == entry.versions[0].value  # the winner first

        resolved = a.topic("team").put("/door", {"open": True, "by": b"ab"})
        after = a.topic("team").get("/door")
        assert after is not None and after.versions == (resolved,)


# -- causal contexts --------------------------------------------------------------------------


def test_a_read_carries_the_context_the_node_gave(store: RestStore, node_dir: Path) -> None:
    team = store.topic("team")
    team.put("/ctx/read", {"v": 1})
    entry = team.get("/ctx/read")
    assert entry is not None and entry.read_context is not None
    raw = httpx.get(store.url + item_path("team", "/ctx/read"), headers=node_auth(node_dir))
    assert entry.context == parse_context_token("team", "/ctx/read", raw.headers[HEADER])
    assert entry.context != VersionVector()


def test_a_write_with_an_old_context_keeps_the_concurrent_one(node_dir: Path) -> None:
    with RestStore(node_dir) as mine, RestStore(node_dir) as theirs:
        key = "/ctx/rmw"
        mine.topic("team").put(key, {"n": 1})
        read = mine.topic("team").get(key)
        assert read is not None
        meanwhile = theirs.topic("team").put(key, {"n": 10})  # blind, after my read

        written = mine.topic("team").put(key, {"n": 2}, read.context)
        assert written.value == {"n": 2} and written.dot.node == mine.node_id
        both = mine.topic("team").get(key)
        assert both is not None and both.conflict
        assert {v.dot for v in both.versions} == {written.dot, meanwhile.dot}
        # `put` answers the version it wrote, even where it does not win.
        assert written in both.versions

        merged = mine.topic("team").put(key, {"n": 12}, both.context)
        after = mine.topic("team").get(key)
        assert after is not None and after.versions == (merged,)

        # A write that read nothing (the empty context) ranks below one with a longer
        # history: `put` still answers the version it wrote, not the winner.
        theirs.topic("team").put("/ctx/loses", {"n": 1})
        winner = theirs.topic("team").put("/ctx/loses", {"n": 2})
        loser = mine.topic("team").put("/ctx/loses", {"n": 3}, VersionVector())
        assert loser.value == {"n": 3} and loser.dot != winner.dot
        held = mine.topic("team").get("/ctx/loses")
        assert held is not None and held.versions == (winner, loser)


def test_a_delete_with_an_old_context_keeps_the_concurrent_version(node_dir: Path) -> None:
    with RestStore(node_dir) as mine, RestStore(node_dir) as theirs:
        key = "/ctx/rm"
        mine.topic("team").put(key, {"n": 1})
        read = mine.topic("team").get(key)
        assert read is not None
        meanwhile = theirs.topic("team").put(key, {"n": 10})
        tombstone = mine.topic("team").delete(key, read.context)
        assert tombstone is not None and tombstone.tombstone
        left = mine.topic("team").get(key)
        assert left is not None and not left.deleted  # the winner may be either version
        assert [v.value for v in left.versions if not v.tombstone] == [{"n": 10}]
        assert {v.dot for v in left.versions} == {tombstone.dot, meanwhile.dot}

        # With a context, a delete writes its tombstone even for a key not held.
        never = mine.topic("team").delete("/ctx/never-held", VersionVector())
        assert never is not None and never.tombstone and never.dot.node == mine.node_id
        assert mine.topic("team").delete("/ctx/never-held") is None  # blind: deleted already


def test_a_context_the_node_cannot_have_given_is_refused(store: RestStore) -> None:
    team = store.topic("team")
    team.put("/ctx/bad", {"v": 1})
    unborn = VersionVector({store.node_id: 10**9})
    with pytest.raises(RestValidationError, match="never made") as refused:
        team.put("/ctx/bad", {"v": 2}, unborn)
    assert refused.value.status == 400 and "\n" not in str(refused.value)
    with pytest.raises(RestValidationError, match="never made"):
        team.delete("/ctx/bad", unborn)
    entry = team.get("/ctx/bad")
    assert entry is not None and entry.value == {"v": 1} and not entry.conflict


def test_a_large_put_returns_the_version_written_with_its_value(store: RestStore) -> None:
    value = {"image": b"\x01" * (200 * 1024)}
    record = store.topic("team").put("/large/a", value)  # the node does not echo it back
    assert record.value == value and record.dot.node == store.node_id
    entry = store.topic("team").get("/large/a")
    assert entry is not None and entry.versions == (record,)


def test_a_context_token_is_bound_to_its_item(store: RestStore) -> None:
    token = context_token("team", "/ctx/a", VersionVector({"alpha-1": 3}))
    assert parse_context_token("team", "/ctx/a", token) == VersionVector({"alpha-1": 3})
    response = store._http.put(item_path("team", "/ctx/b"), json={"v": 1}, headers={HEADER: token})
    assert response.status_code == 400 and "another item" in response.json()["error"]


async def test_contexts_pass_through_the_watch(node_dir: Path) -> None:
    with RestStore(node_dir) as watcher, RestStore(node_dir) as writer:
        watch = watcher.topic("team").watch("/ctx/w")
        assert await watch.wait_connected(WAIT)
        first = writer.topic("team").put("/ctx/w/a", {"v": 1})
        change = await next_change(watch)
        assert change.entry is not None and change.entry.read_context is not None
        assert change.entry.context.covers(first.dot)

        writer.topic("team").put("/ctx/w/a", {"v": 2})  # the first event did not show it
        await next_change(watch)
        watcher.topic("team").put("/ctx/w/a", {"v": 3}, change.entry.context)
        conflict = await next_change(watch)
        assert conflict.entry is not None and len(conflict.entry.versions) == 2
        resolved = watcher.topic("team").put("/ctx/w/a", {"v": 4}, conflict.entry.context)
        entry = writer.topic("team").get("/ctx/w/a")
        assert entry is not None and entry.versions == (resolved,)
        watch.close()


def test_the_client_does_not_load_the_server() -> None:
    code = "import sys, wmds.api.client; sys.exit('fastapi' in sys.modules)"
    assert subprocess.run([sys.executable, "-c", code], timeout=60).returncode == 0


# -- watch ------------------------------------------------------------------------------------


async def test_watch_sees_a_write_of_another_client(node_dir: Path) -> None:
    with RestStore(node_dir) as watcher, RestStore(node_dir) as writer:
        watch = watcher.topic("team").watch("/w")
        assert await watch.wait_connected(WAIT)
        writer.topic("team").put("/other", {"skip": True})  # outside the prefix
        writer.topic("team").put("/w/a", {"v": 1, "b": b"\x01"})
        change = await next_change(watch)
        assert change.topic == "team" and change.key == "/w/a" and change.local
        assert change.entry is not None and change.entry.value == {"v": 1, "b": b"\x01"}
        assert change.entry.winner.dot.node == writer.node_id

        writer.topic("team").delete("/w/a")
        change = await next_change(watch)
        assert change.key == "/w/a" and change.entry is not None and change.entry.deleted

        watch.close()
        with pytest.raises(StopAsyncIteration):
            await next_change(watch)


def test_a_watch_made_outside_an_event_loop_starts_in_the_loop_that_reads_it(
    store: RestStore,
) -> None:
    watch = store.topic("team").watch("/sync")  # no running loop: connects at first use

    async def read() -> KeyChanged:
        assert await watch.wait_connected(WAIT)
        await asyncio.to_thread(store.topic("team").put, "/sync/a", {"v": 1})
        return await next_change(watch)

    try:
        assert asyncio.run(read()).key == "/sync/a"
    finally:
        watch.close()


async def test_closing_the_store_ends_its_watches(node_dir: Path) -> None:
    store = RestStore(node_dir)
    async with store.topic("team").watch("/x") as watch:
        assert await watch.wait_connected(WAIT)
        waiting = asyncio.ensure_future(anext(watch))
        await asyncio.sleep(0.05)
        store.close()
        with pytest.raises(StopAsyncIteration):
            await asyncio.wait_for(waiting, WAIT)
    assert watch.closed


async def test_watch_reconnects_when_the_node_restarts(
    spawn: Spawn, caplog: pytest.LogCaptureFixture
) -> None:
    caplog.set_level(logging.INFO, logger="wmds.api.client")
    net, rest = private_net(), f"127.0.0.1:{free_port()}"
    first = spawn("alpha", "a", net, rest)
    url = first.wait_serving()
    token = first.token
    with RestStore(first.data, backoff=(0.05, 0.3)) as store:
        store.topic("team").put("/r/kept", {"v": 1})
        store.topic("team").put("/r/gone", {"v": 1})
        watch = store.topic("team").watch("/r")
        assert await watch.wait_connected(WAIT)
        store.topic("team").put("/r/gone", {"v": 2})  # seen live by the watch
        assert (await next_change(watch)).key == "/r/gone"
        await asyncio.to_thread(first.stop)
        assert not watch.connected or await _dropped(watch)
        offline = RestStore(url, token=token)
        with offline, pytest.raises(RestStoreError, match="cannot reach"):
            offline.topic("team").get("/r/kept")

        # While the watch cannot reach it, the node changes: /r/kept is rewritten and
        # /r/gone deleted (through a run of the node on another REST port).
        aside = spawn("alpha", "a", net)
        aside_url = await asyncio.to_thread(aside.wait_serving)
        assert aside_url != url and aside.token == token  # the token is kept across runs
        with RestStore(aside_url, token=token) as other:
            other.topic("team").put("/r/kept", {"v": 2})
            other.topic("team").delete("/r/gone")
        await asyncio.to_thread(aside.stop)
        assert not watch.connected

        back = spawn("alpha", "a", net, rest)
        assert await asyncio.to_thread(back.wait_serving) == url
        assert await watch.wait_connected(WAIT)

        # Caught up: the current keys again, and the key deleted while away as gone.
        seen: dict[str, KeyChanged] = {}

        def caught_up() -> bool:
            kept, gone = seen.get("/r/kept"), seen.get("/r/gone")
            return (
                kept is not None
                and kept.entry is not None
                and kept.entry.value == {"v": 2}
                and gone is not None
                and (gone.entry is None or gone.entry.deleted)
            )

        while not caught_up():
            change = await next_change(watch)
            seen[change.key] = change
        assert not seen["/r/kept"].local

        store.topic("team").put("/r/new", {"v": 3})
        assert (await next_change(watch)).key == "/r/new"
        assert watch.reconnects >= 1 and watch.last_error
        watch.close()
    messages = [record.getMessage() for record in caplog.records]
    assert any("dropped" in message for message in messages), messages
    assert any("reconnected" in message for message in messages), messages


async def _dropped(watch: RestWatch) -> bool:
    deadline = time.monotonic() + WAIT
    while watch.connected:
        if time.monotonic() > deadline:
            return False
        await asyncio.sleep(0.02)
    return True


# -- errors -----------------------------------------------------------------------------------


def test_a_bad_url_is_a_clear_error() -> None:
    with pytest.raises(RestStoreError, match="not a node URL"):
        RestStore("localhost:47080")
    with RestStore(f"http://127.0.0.1:{free_port()}") as store:
        with pytest.raises(RestStoreError, match=r"cannot reach node at http://127\.0\.0\.1"):
            _ = store.node_id
        with pytest.raises(RestStoreError, match="cannot reach node"):
            store.topic("team").put("/k", {"v": 1})


def test_the_token_comes_from_the_data_dir_the_env_or_the_caller(
    node_dir: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.delenv("WMDS_TOKEN", raising=False)
    token = node_token(node_dir)
    with RestStore(node_dir) as by_dir, RestStore(node_dir / "node.json") as by_file:
        url = by_dir.url
        assert by_dir.node_id == by_file.node_id
    with RestStore(url) as bare, pytest.raises(RestAuthError) as refused:
        _ = bare.node_id
    message = str(refused.value)
    assert refused.value.status == 401 and "\n" not in message
    assert f"node at {url} needs its token" in message
    assert "data directory" in message and "WMDS_TOKEN" in message
    with RestStore(url, token="x" * 43) as wrong, pytest.raises(RestAuthError, match="given"):
        wrong.topics()
    with RestStore(url, token=token) as given:
        assert given.topics() is not None
    monkeypatch.setenv("WMDS_TOKEN", token)
    with RestStore(url) as from_env:
        assert from_env.name == "alpha"
    monkeypatch.setenv("WMDS_TOKEN", "y" * 43)  # set, it wins over the file's
    with RestStore(node_dir) as overridden, pytest.raises(RestAuthError, match=r"\$WMDS_TOKEN"):
        overridden.status()
    with pytest.raises(RestStoreError, match="not a node URL"):
        RestStore(node_dir / "nothing-here")


async def test_a_watch_without_the_token_says_why_it_cannot_connect(
    node_dir: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.delenv("WMDS_TOKEN", raising=False)
    with RestStore(node_dir) as good:
        url = good.url
    with RestStore(url, backoff=(0.05, 0.1)) as store:
        watch = store.topic("team").watch("/w")
        assert not await watch.wait_connected(1.0)
        assert "needs its token" in watch.last_error
        watch.close()


def test_a_silent_node_is_a_timeout() -> None:
    with socket.socket() as listener:
        listener.bind(("127.0.0.1", 0))
        listener.listen(8)  # accepts connections (in the kernel) and never answers
        port = listener.getsockname()[1]
        with (
            RestStore(f"http://127.0.0.1:{port}", timeout=0.3) as store,
            pytest.raises(RestStoreError, match="did not answer in time"),
        ):
            store.status()


def test_refusals_carry_the_api_text(store: RestStore) -> None:
    with pytest.raises(RestStoreError, match=r"Not Found: GET /api/v1/nowhere") as not_found:
        store.request("GET", "/api/v1/nowhere")
    assert not_found.value.status == 404 and "\n" not in str(not_found.value)

    with pytest.raises(RestNotSubscribedError, match="not subscribed") as absent:
        store.unsubscribe("never-held")
    assert absent.value.status == 404

    with pytest.raises(RestValidationError, match="not valid base64") as invalid:
        store.topic("team").put("/bad", {"img": {"$bytes": "!!!"}})
    assert invalid.value.status == 422 and isinstance(invalid.value, ValidationError)
    assert "\n" not in str(invalid.value)

    with pytest.raises(RestValidationError) as too_deep:
        store.topic("team").put("/deep", _nested(40))
    assert too_deep.value.status == 422


def test_bad_names_are_refused_before_sending(store: RestStore) -> None:
    with pytest.raises(RestValidationError) as bad_topic:
        store.topic("Not A Topic")
    assert bad_topic.value.status is None
    with pytest.raises(RestValidationError):
        store.topic("team").put("no-leading-slash", {"v": 1})
    with pytest.raises(RestValidationError):
        store.topic("team").watch("bad prefix")


def _nested(depth: int) -> dict[str, object]:
    value: dict[str, object] = {"leaf": 1}
    for _ in range(depth):
        value = {"d": value}
    return value


def test_parse_dot() -> None:
    assert parse_dot("alpha-1a2b:17") == Dot("alpha-1a2b", 17)
    with pytest.raises(ValueError):
        parse_dot("nocounter")


# -- writers ----------------------------------------------------------------------------------

COMMANDER = {"id": "commander-aa0001", "name": "commander", "role": "commander", "verified": True}


def test_the_writers_of_an_item_are_read_by_origin() -> None:
    """Every version's ``writer``, keyed by its dot's origin (a later epoch's origin too);
    a malformed dot or writer, or a version without one (an older node), is skipped."""
    announced = {"id": "op-2", "name": "op", "role": "operator", "verified": False}
    item = {
        "dot": "commander-aa0001.77:3",
        "writer": COMMANDER,
        "siblings": [
            {"dot": "commander-aa0001.77:3", "writer": COMMANDER},
            {"dot": "op-2:5", "writer": {**announced, "extra": 1}},
            {"dot": "no-counter", "writer": COMMANDER},
            {"dot": "x-1:1", "writer": {"id": 3, "name": "x", "role": "", "verified": True}},
            {"dot": "y-1:1", "writer": {"id": "y-1", "name": "y", "role": "", "verified": "yes"}},
            {"dot": "z-1:1"},
        ],
    }
    assert writers_of(item) == {
        "commander-aa0001.77": COMMANDER,
        "op-2": announced,
        "y-1": {"id": "y-1", "name": "y", "role": "", "verified": False},  # only true is true
    }
    assert writers_of({"topic": "t", "key": "/k", "writer": None, "siblings": []}) == {}
    assert writers_of(None) == {}


def test_the_store_remembers_the_writer_of_what_it_read(node_dir: Path) -> None:
    """The development mode (a node without credential): a version's writer is what its
    node announced, ``verified`` false, so `writer` (verified only) is None; `writer_info`
    has the announced name and role. Nothing is known of an origin before it is read."""
    with RestStore(node_dir) as writer, RestStore(node_dir) as reader:
        record = writer.topic("team").put("/writers/a", {"v": 1})
        origin = record.dot.node
        assert writer.writer_info(origin) == {
            "id": writer.node_id,
            "name": "alpha",
            "role": "operator",
            "verified": False,
        }
        assert writer.writer(origin) is None  # announced, not verified
        assert writer.member is None and writer.team == ""
        assert "development mode" in writer.trust and writer.insecure

        assert reader.writer_info(origin) is None  # not read through this store yet
        assert reader.topic("team").get("/writers/a") is not None
        info = reader.writer_info(origin)
        assert info is not None and info["id"] == writer.node_id and not info["verified"]


def test_the_writer_is_the_verified_member_and_the_oldest_is_forgotten(
    store: RestStore, monkeypatch: pytest.MonkeyPatch
) -> None:
    origin = "commander-aa0001.77"
    store.remember_writers({"dot": f"{origin}:1", "writer": COMMANDER, "siblings": []})
    assert store.writer(origin) == Member("commander-aa0001", "commander", "commander")
    assert store.writer("commander-aa0001") is None  # another origin: never read
    # a later answer for that origin replaces it (here: not verified any more)
    store.remember_writers({"dot": f"{origin}:2", "writer": {**COMMANDER, "verified": False}})
    assert store.writer(origin) is None and store.writer_info(origin) is not None

    monkeypatch.setattr(rest_client, "WRITERS_MAX", 2)
    for name in ("a-1", "b-1", "c-1"):
        store.remember_writers({"dot": f"{name}:1", "writer": {**COMMANDER, "id": name}})
    assert store.writer_info(origin) is None and store.writer_info("a-1") is None
    assert store.writer("b-1") is not None and store.writer("c-1") is not None


async def test_watch_events_bring_their_writers(node_dir: Path) -> None:
    with RestStore(node_dir) as watcher, RestStore(node_dir) as writer:
        watch = watcher.topic("team").watch("/ww")
        assert await watch.wait_connected(WAIT)
        record = writer.topic("team").put("/ww/a", {"v": 1})
        change = await next_change(watch)
        assert change.entry is not None and change.entry.winner.dot == record.dot
        info = watcher.writer_info(record.dot.node)
        assert info is not None and info["id"] == writer.node_id and info["name"] == "alpha"
        watch.close()


# -- the services, attached -------------------------------------------------------------------


def test_world_model_runs_on_a_rest_store(store: RestStore) -> None:
    world = WorldModel(store)
    poi_id, poi = world.add_poi(3.0, 4.5, "door")
    assert world.poi(poi_id) == poi and poi.designated_by == store.node_id
    assert poi_id in world.pois()
    world.remove_poi(poi_id)
    assert poi_id not in world.pois() and poi_id in world.pois(include_removed=True)
    world.start_alert("smoke")
    assert store.node_id in world.alerts()
