"""`RestStore`: the `WorldStore` protocol over a running node's REST API (httpx).

A process that attaches to a node instead of embedding one (``wm-console --attach URL``)
hands a `RestStore` to the world model services (`wmds.services.world.WorldModel` and the
services built on it); they run unchanged, since they are written against
`wmds.services.store` only::

    store = RestStore("~/wm/op1")  # the node's data directory: its URL and token
    world = WorldModel(store)
    world.add_poi(3.0, 4.5, "door")
    async with store.topic("pois").watch("/pois") as changes:
        async for change in changes: ...

The node is named by its data directory or ``node.json`` (which hold its URL and token), or
by its URL (then the token comes from ``$WMDS_TOKEN`` or ``token=``); ``$WMDS_TOKEN``, when
set, beats the file's token, and ``token=`` beats both (`wmds.api.auth`). A node that
refuses the token is a `RestAuthError` saying which node was reached and how to give it.

What differs from an embedded node (`wmds.aio.Node`):

* **Reads and writes are blocking HTTP requests** (`httpx.Client`). Never use a `RestStore`
  from the event loop that serves the same node's API: the request would wait for a loop it
  blocks. Attaching to another process (the console's case) is fine; a slow node stalls the
  caller for at most `timeout` seconds. `RestStore.blocking` says so to a caller that runs
  such calls in a worker thread (the console's read model does).
* **Contexts travel as tokens.** A read (`get`, a watch event) decodes the API's ``context``
  token into the entry's `read_context`, so ``entry.context`` is what that read saw, as with
  an embedded node; `put` and `delete` send a given `context` back as the ``WM-Context``
  header, so the write supersedes exactly the versions read and keeps any version written
  meanwhile as a sibling (without a context the write is blind: it supersedes every version
  the node holds). The API exposes each version's value and dot but not its own context, so
  the `Record` objects built here have an empty `VersionVector` as context (`Record.rank`
  is not meaningful); `put` returns the record of the version it wrote (the answer's
  ``written`` dot), even when the write left a conflict; `put_entry` (and `delete_entry`)
  also the item the answer holds, as a `get` right after the write would read it.
* **Deleted keys read as absent**: the API answers 404 for a key whose versions are all
  tombstones, so `get` returns None for it (a write after it is then blind, unless given a
  context), and a blind `delete` of such a key returns None (a node's own
  `TopicHandle.delete` would write one more tombstone); a `delete` with a context always
  writes its tombstone. Tombstone *siblings* of a live key are kept, as records whose value
  is None.
* **Writers are remembered from what was read.** Every version the API returns names its
  ``writer`` (``{"id", "name", "role", "verified"}``: the member of its dot's origin). The
  store keeps the latest one seen per origin, from reads, writes and watch events, and
  `writer(origin)` answers as `wmds.aio.Node.writer` does: the verified member (name and
  role from its certificate), or None when the node did not verify it (the development
  mode: the name and role are what the writer announced, `writer_info` has them) or no
  version of that origin was read here yet.
* **Watches** (`RestWatch`) read the server-sent event stream of ``.../watch`` with an
  `httpx.AsyncClient` in a task of the caller's event loop. A dropped connection is retried
  with exponential backoff (logged on the ``wmds.api.client`` logger); after a reconnection
  the keys under the prefix are read again and reported as changes, and keys this watch saw
  live that are gone are reported with ``entry=None``, so a consumer catches up on what it
  missed. A stream the node closes (the reader fell behind, changes were lost, the node
  stops: its last ``event: closed``) is reconnected the same way. An event the node sent
  without its values (``value_omitted``: they encode to more than 64 KiB) is completed by
  a GET of the item, so the consumer sees the values as from any other event. Iteration
  never raises: it ends (``StopAsyncIteration``) only when closed.

Every failure of a call is a `RestStoreError` whose message is one line (node unreachable at
URL, timed out, or the API's own ``{"error": ...}`` text). Bytes inside values travel as
``{"$bytes": "<base64>"}`` in both directions (`wmds.api.values`).
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import os
import threading
from collections.abc import AsyncIterator, Callable, Iterator
from typing import Any, TypeVar
from urllib.parse import quote

import httpx

from wmds.aio.watch import WATCH_MAXSIZE
from wmds.api.auth import (
    NodeFileError,
    NodeTarget,
    auth_headers,
    refusal_message,
    resolve_node,
)
from wmds.api.context_token import HEADER, ContextTokenError, context_token, parse_context_token
from wmds.api.paths import API_PREFIX, KEEPALIVE_S, item_path
from wmds.api.values import from_json, to_json
from wmds.core.dot import Dot
from wmds.core.errors import NotSubscribedError, ValidationError, WmdsError
from wmds.core.events import KeyChanged
from wmds.core.ids import Value, check_key, check_prefix, check_topic
from wmds.core.record import Entry, Record
from wmds.core.vclock import VersionVector
from wmds.security.team_policy import Member

log = logging.getLogger("wmds.api.client")

DEFAULT_TIMEOUT = 10.0  # s for one request
BACKOFF_MIN_S = 0.25  # first wait before reconnecting a watch
BACKOFF_MAX_S = 5.0  # longest wait between two reconnection attempts
WATCH_READ_TIMEOUT_S = 3 * KEEPALIVE_S  # silence after which a watch stream counts as dropped
WRITERS_MAX = 4096  # origins whose writer is remembered (the oldest seen is forgotten first)

_NO_CONTEXT = VersionVector()
_T = TypeVar("_T")


class RestStoreError(WmdsError):
    """A call to the node's REST API failed; the message is one line saying why.

    `status` is the HTTP status of a refusal (None when no answer came); `url` the node's.
    """

    def __init__(self, message: str, *, url: str = "", status: int | None = None) -> None:
        super().__init__(message)
        self.url = url
        self.status = status


class RestValidationError(RestStoreError, ValidationError):
    """The node refused a topic, key, prefix or value (422), found it too large (413), or
    refused a write's context (400: not one a read of this item returned)."""


class RestNotSubscribedError(RestStoreError, NotSubscribedError):
    """The node does not hold the topic (404 on a read, 409 on a write)."""


class RestAuthError(RestStoreError):
    """The node refused the token, or that none was given (401); the message says which node
    was reached and how to give its token."""


TOKEN_HOW = "give its data directory or node.json instead of its URL"


# -- wire format -----------------------------------------------------------------------------


def parse_dot(text: str) -> Dot:
    """A dot from its ``"node-id:counter"`` form (`ValueError` if malformed)."""
    node, sep, counter = str(text).rpartition(":")
    if not sep or not node:
        raise ValueError(f"not a dot (node-id:counter): {text!r}")
    return Dot(node, int(counter))


def record_from_json(topic: str, key: str, version: dict[str, Any]) -> Record:
    """A version (``{"value", "dot", ...}``) as a `Record` with an empty context."""
    value = version.get("value")
    if version.get("tombstone"):
        value = None
    return Record(
        topic,
        key,
        None if value is None else from_json(value),
        parse_dot(version["dot"]),
        _NO_CONTEXT,
    )


def entry_from_json(item: dict[str, Any]) -> Entry | None:
    """An item or watch event as an `Entry` (every sibling, winner first) whose
    `read_context` is the one its ``context`` token carries; None if it holds no version.
    A token that does not decode raises `wmds.api.context_token.ContextTokenError`."""
    topic, key = item["topic"], item["key"]
    siblings = item.get("siblings") or []
    if not siblings and item.get("dot"):
        siblings = [{"value": item.get("value"), "dot": item["dot"]}]
    versions = tuple(record_from_json(topic, key, version) for version in siblings)
    if not versions:
        return None
    token = item.get("context")
    context = parse_context_token(topic, key, token) if isinstance(token, str) else None
    return Entry(topic, key, versions, read_context=context)


def written_record(item: dict[str, Any], *, tombstone: bool = False) -> Record | None:
    """The version a PUT or DELETE answer says the request wrote (its ``written`` dot) among
    the item's siblings; else the answer's winner, or with `tombstone` its first tombstone
    (None if it holds no version)."""
    entry = entry_from_json(item)
    if entry is None:
        return None
    written = item.get("written")
    if isinstance(written, str):
        dot = parse_dot(written)
        for version in entry.versions:
            if version.dot == dot:
                return version
    if tombstone:
        return next((version for version in entry.versions if version.tombstone), entry.winner)
    return entry.winner


def record_is_tombstone(item: dict[str, Any]) -> bool:
    """Whether the version an answer says was written (its ``written`` dot) is a tombstone."""
    written = item.get("written")
    for sibling in item.get("siblings") or []:
        if sibling.get("dot") == written:
            return bool(sibling.get("tombstone"))
    return False


def writer_from_json(writer: Any) -> dict[str, Any] | None:
    """A version's ``writer`` JSON, checked: ``{"id", "name", "role", "verified"}`` with
    strings and a bool (None when it is missing or malformed)."""
    if not isinstance(writer, dict):
        return None
    fields = {name: writer.get(name) for name in ("id", "name", "role")}
    if not all(isinstance(value, str) for value in fields.values()) or not fields["id"]:
        return None
    verified = writer.get("verified")
    return {**fields, "verified": verified is True}


def writers_of(item: Any) -> dict[str, dict[str, Any]]:
    """The writer of each version of an item or watch event, by its dot's origin."""
    found: dict[str, dict[str, Any]] = {}
    if not isinstance(item, dict):
        return found
    versions = [item, *(v for v in item.get("siblings") or () if isinstance(v, dict))]
    for version in versions:
        writer = writer_from_json(version.get("writer"))
        dot = version.get("dot")
        if writer is None or not isinstance(dot, str):
            continue
        try:
            found[parse_dot(dot).node] = writer
        except ValueError:
            continue
    return found


def change_from_json(event: dict[str, Any]) -> KeyChanged:
    """A watch stream event as the `KeyChanged` a node's own watch would yield."""
    return KeyChanged(
        event["topic"], event["key"], entry_from_json(event), bool(event.get("local"))
    )


class SseDecoder:
    """The ``data:`` events of a server-sent event stream, one line at a time: `feed` returns
    the event (decoded JSON) that a line completes, else None. Used by the async watch here
    and by the `wmds watch` command."""

    def __init__(self) -> None:
        self._data: list[str] = []

    def feed(self, line: str) -> Any:
        if line.startswith(":"):
            return None
        if line == "":
            data, self._data = self._data, []
            return json.loads("\n".join(data)) if data else None
        field, _, rest = line.partition(":")
        if field == "data":
            self._data.append(rest[1:] if rest.startswith(" ") else rest)
        return None


async def _sse_events(lines: AsyncIterator[str]) -> AsyncIterator[dict[str, Any]]:
    """The ``data:`` events of a server-sent event stream, decoded from JSON."""
    decoder = SseDecoder()
    async for line in lines:
        event = decoder.feed(line)
        if event is not None:
            yield event


def _error_text(response: httpx.Response, url: str) -> str:
    try:
        data = response.json()
    except ValueError:
        data = None
    message = data.get("error") if isinstance(data, dict) else None
    if isinstance(message, str) and message:
        return message
    return f"node at {url} answered {response.status_code} {response.reason_phrase}".rstrip()


def _refusal(
    response: httpx.Response, url: str, target: NodeTarget | None = None, how: str = TOKEN_HOW
) -> RestStoreError:
    status = response.status_code
    if status == 401:
        return RestAuthError(refusal_message(target or NodeTarget(url), how), url=url, status=401)
    message = _error_text(response, url)
    if status in (400, 413, 422):
        return RestValidationError(message, url=url, status=status)
    if status == 409 or (status == 404 and "is not subscribed" in message):
        return RestNotSubscribedError(message, url=url, status=status)
    return RestStoreError(message, url=url, status=status)


def _transport_error(exc: Exception, url: str) -> RestStoreError:
    if isinstance(exc, httpx.TimeoutException):
        return RestStoreError(
            f"node at {url} did not answer in time ({exc.__class__.__name__})", url=url
        )
    if isinstance(exc, httpx.ConnectError):
        return RestStoreError(f"cannot reach node at {url}: is it running? ({exc})", url=url)
    return RestStoreError(f"talking to node at {url} failed: {exc or type(exc).__name__}", url=url)


def _check(check: Any, text: str, url: str) -> str:
    try:
        return str(check(text))
    except ValidationError as exc:
        raise RestValidationError(str(exc), url=url) from None


# -- the store -------------------------------------------------------------------------------


def store_target(node: str | os.PathLike[str], token: str | None = None) -> NodeTarget:
    """The node `node` names (a URL, a data directory or a node.json) and the token to send:
    `token` if given, else ``$WMDS_TOKEN``, else the node.json's (`RestStoreError` if none
    of these forms)."""
    text = os.fspath(node).strip()
    if not text.startswith(("http://", "https://")) and not os.path.exists(
        os.path.expanduser(text)
    ):
        raise RestStoreError(
            f"not a node URL (http://HOST:PORT), data directory or node.json: {text!r}", url=text
        )
    try:
        target = resolve_node(text, option="node")
    except NodeFileError as exc:
        raise RestStoreError(str(exc), url=text) from None
    if token is not None:
        return NodeTarget(target.url, token, "the token given", target.node_file, target.expected)
    return target


class RestStore:
    """A node's local store through its REST API: `node` is its data directory or node.json
    (its URL and token), or its URL (``http://HOST:PORT``, with `token` or ``$WMDS_TOKEN``).

    Nothing is sent until first use: `node_id`, `name` and `role` come from
    ``GET /api/v1/node`` once, then are cached (`status()` reads the node afresh). Use
    ``with RestStore(node) as store:`` or call `close()`, which also closes open watches.
    `token_how` ends the message of a refused token (how the user gives the right one).
    """

    blocking = True  # every call is a blocking HTTP request: keep it off an event loop

    def __init__(
        self,
        node: str | os.PathLike[str],
        *,
        token: str | None = None,
        timeout: float = DEFAULT_TIMEOUT,
        backoff: tuple[float, float] = (BACKOFF_MIN_S, BACKOFF_MAX_S),
        read_timeout: float = WATCH_READ_TIMEOUT_S,
        token_how: str = TOKEN_HOW,
    ) -> None:
        self.target = store_target(node, token)
        url = self.url = self.target.url
        self.token_how = token_how
        self.timeout = timeout
        self.backoff = backoff
        self.read_timeout = read_timeout
        self.headers = auth_headers(self.target.token)
        # One TLS context for the client and every watch's: making one loads the CA bundle
        # (about 50 ms), which each watch would otherwise do on its event loop's thread.
        self.ssl_context = httpx.create_ssl_context()
        try:
            self._http = httpx.Client(
                base_url=url, timeout=timeout, headers=self.headers, verify=self.ssl_context
            )
        except (httpx.InvalidURL, ValueError) as exc:
            raise RestStoreError(f"not a node URL: {url!r} ({exc})", url=url) from None
        self._info: dict[str, Any] | None = None
        self._writers: dict[str, dict[str, Any]] = {}  # origin -> writer JSON, oldest first
        self._watches: set[RestWatch] = set()
        self._lock = threading.Lock()
        self._closed = False

    def __repr__(self) -> str:
        return f"RestStore({self.url!r})"

    def __enter__(self) -> RestStore:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Close the HTTP connections and every watch still open."""
        self._closed = True
        with self._lock:
            watches = list(self._watches)
        for watch in watches:
            watch.close()
        self._http.close()

    # -- requests ----------------------------------------------------------------------

    @contextlib.contextmanager
    def _transport(self) -> Iterator[None]:
        try:
            yield
        except httpx.HTTPError as exc:
            raise _transport_error(exc, self.url) from None
        except httpx.InvalidURL as exc:
            raise RestStoreError(
                f"not a valid request to {self.url}: {exc}", url=self.url
            ) from None

    def request(
        self,
        method: str,
        path: str,
        *,
        body: Any = None,
        params: dict[str, str] | None = None,
        headers: dict[str, str] | None = None,
    ) -> Any:
        """One request; the answer's JSON, or `RestStoreError` (4xx with the API's text)."""
        if self._closed:
            raise RestStoreError(f"the client of node at {self.url} is closed", url=self.url)
        with self._transport():
            response = self._http.request(method, path, json=body, params=params, headers=headers)
        if response.status_code >= 400:
            raise self.refusal(response)
        try:
            return response.json()
        except ValueError:
            raise RestStoreError(
                f"node at {self.url} answered something that is not JSON", url=self.url
            ) from None

    def refusal(self, response: httpx.Response) -> RestStoreError:
        """The error of a 4xx answer of this node (a 401 says how to give the token)."""
        return _refusal(response, self.url, self.target, self.token_how)

    # -- identity and state -------------------------------------------------------------

    def _node_info(self) -> dict[str, Any]:
        if self._info is None:
            self._info = self.status()
        return self._info

    @property
    def node_id(self) -> str:
        return str(self._node_info()["id"])

    @property
    def name(self) -> str:
        return str(self._node_info()["name"])

    @property
    def role(self) -> str:
        return str(self._node_info()["role"])

    def status(self) -> dict[str, Any]:
        """The node's JSON now (``GET /api/v1/node``): identity, security, topics, peers
        with their sync state, counters; see `wmds.api.models.NodeInfo`."""
        info = self.request("GET", f"{API_PREFIX}/node")
        if not isinstance(info, dict) or "id" not in info:
            raise RestStoreError(f"node at {self.url} answered no node description", url=self.url)
        self._info = info
        return info

    @property
    def member(self) -> Member | None:
        """The team member the node runs as (its credential's), or None in the development
        mode (team key only), as ``GET /api/v1/node`` said (cached; `status` reads it again)."""
        found = self._node_info().get("member")
        if not isinstance(found, dict):
            return None
        fields = [found.get(name, "") for name in ("id", "name", "role", "robot")]
        if not all(isinstance(value, str) for value in fields) or not fields[0]:
            return None
        return Member(*fields)

    @property
    def team(self) -> str:
        """The team id of the node's member ("" in the development mode)."""
        found = self._node_info().get("member")
        team = found.get("team") if isinstance(found, dict) else None
        return team if isinstance(team, str) else ""

    @property
    def trust(self) -> str:
        """One line on whose records the node believes (`wmds.aio.Node.trust`)."""
        return str(self._node_info().get("trust") or "")

    @property
    def insecure(self) -> bool:
        """True when the node's datagrams are neither encrypted nor authenticated."""
        return bool(self._node_info().get("insecure"))

    def writer(self, origin: str) -> Member | None:
        """The verified member who writes under dot origin `origin` (`Record.dot.node`), as
        the node said of a version of it read here (`wmds.aio.Node.writer`): None when the
        node does not verify writers (the development mode), or when nothing it wrote has
        been read through this store yet. Its robot is not in the API's answer: ""."""
        found = self.writer_info(origin)
        if found is None or not found["verified"]:
            return None
        return Member(found["id"], found["name"], found["role"])

    def writer_info(self, origin: str) -> dict[str, Any] | None:
        """The ``writer`` JSON the node gave last for a version of origin `origin`:
        ``{"id", "name", "role", "verified"}`` (a copy), or None. With ``verified`` false
        the name and role are the ones the writer announced, not a certificate's."""
        with self._lock:
            found = self._writers.get(origin)
        return None if found is None else dict(found)

    def remember_writers(self, item: Any) -> None:
        """Keep the writer of every version of an item or watch event (by origin)."""
        found = writers_of(item)
        if not found:
            return
        with self._lock:
            writers = self._writers
            for origin, writer in found.items():
                writers.pop(origin, None)
                writers[origin] = writer
            while len(writers) > WRITERS_MAX:
                del writers[next(iter(writers))]

    def peers(self) -> list[dict[str, Any]]:
        """The node's peers now: id, name, role, address, last_heard_s, sync per topic."""
        return list(self.status().get("peers") or [])

    def topics(self) -> list[str]:
        """The topics the node holds."""
        return list(self.request("GET", f"{API_PREFIX}/topics")["topics"])

    # -- topics --------------------------------------------------------------------------

    def topic(self, name: str) -> RestTopic:
        return RestTopic(self, _check(check_topic, name, self.url))

    def subscribe(self, topic: str) -> None:
        topic = _check(check_topic, topic, self.url)
        self.request("POST", f"{API_PREFIX}/subscriptions", body={"topic": topic})

    def unsubscribe(self, topic: str) -> None:
        topic = _check(check_topic, topic, self.url)
        self.request("DELETE", f"{API_PREFIX}/subscriptions/{quote(topic, safe='')}")

    def _opened(self, watch: RestWatch) -> None:
        with self._lock:
            self._watches.add(watch)

    def _closed_watch(self, watch: RestWatch) -> None:
        with self._lock:
            self._watches.discard(watch)


class RestTopic:
    """One topic of the node, through the REST API (the `TopicStore` protocol)."""

    def __init__(self, store: RestStore, name: str) -> None:
        self.store = store
        self.name = name

    def __repr__(self) -> str:
        return f"RestTopic({self.store.url!r}, {self.name!r})"

    def _path(self, key: str) -> str:
        return item_path(self.name, _check(check_key, key, self.store.url))

    def _headers(self, key: str, context: VersionVector | None) -> dict[str, str] | None:
        if context is None:
            return None
        return {HEADER: context_token(self.name, _check(check_key, key, self.store.url), context)}

    def _decoded(self, read: Callable[[], _T]) -> _T:
        """`read()` of an answer; a context token that does not decode is a `RestStoreError`."""
        try:
            return read()
        except ContextTokenError as exc:
            raise RestStoreError(
                f"node at {self.store.url} answered a context that cannot be read: {exc}",
                url=self.store.url,
            ) from None

    def put(self, key: str, value: Value, context: VersionVector | None = None) -> Record:
        """Write `value` at `key`; the version written, as the node answers it.

        With `context` (``get(key).context``) the write supersedes exactly the versions that
        read returned, and a version written meanwhile stays as a sibling (then ``get``
        shows both); without, it is blind and supersedes every version the node holds."""
        return self.put_entry(key, value, context)[0]

    def put_entry(
        self, key: str, value: Value, context: VersionVector | None = None
    ) -> tuple[Record, Entry | None]:
        """`put`, with the item as the node answered it: every version it holds of `key`
        after the write, with the context of that read (None when the answer left the
        values out: they encode to more than the API sends inline)."""
        item = self.store.request(
            "PUT", self._path(key), body=to_json(value), headers=self._headers(key, context)
        )
        self.store.remember_writers(item)
        record = self._decoded(lambda: written_record(item))
        if record is None:
            raise RestStoreError(
                f"node at {self.store.url} answered a write of {key} with no version",
                url=self.store.url,
            )
        if item.get("value_omitted") and record.value is None and not record_is_tombstone(item):
            # A large value is not echoed back: the version written holds the value sent.
            record = Record(record.topic, record.key, value, record.dot, record.context)
        return record, self._answered(item)

    def delete(self, key: str, context: VersionVector | None = None) -> Record | None:
        """Write a tombstone for `key`: the tombstone written. With `context` it supersedes
        exactly what that read returned (a version written meanwhile stays live) and is
        written even if the node holds no version of `key`; without, it supersedes every
        version held, and None is returned when the node holds no live version."""
        return self.delete_entry(key, context)[0]

    def delete_entry(
        self, key: str, context: VersionVector | None = None
    ) -> tuple[Record | None, Entry | None]:
        """`delete`, with the item as the node answered it (see `put_entry`); (None, None)
        when nothing was written."""
        try:
            item = self.store.request(
                "DELETE", self._path(key), headers=self._headers(key, context)
            )
        except RestStoreError as exc:
            if exc.status == 404 and not isinstance(exc, RestNotSubscribedError):
                return None, None
            raise
        self.store.remember_writers(item)
        record = self._decoded(lambda: written_record(item, tombstone=True))
        return record, self._answered(item)

    def _answered(self, item: dict[str, Any]) -> Entry | None:
        if item.get("value_omitted"):
            return None
        return self._decoded(lambda: entry_from_json(item))

    def get(self, key: str) -> Entry | None:
        """Every version held of `key` (winner first), with the `context` of this read;
        None if absent or deleted."""
        try:
            item = self.store.request("GET", self._path(key))
        except RestStoreError as exc:
            if exc.status == 404 and not isinstance(exc, RestNotSubscribedError):
                return None
            raise
        self.store.remember_writers(item)
        return self._decoded(lambda: entry_from_json(item))

    def keys(self, prefix: str = "/") -> list[str]:
        prefix = _check(check_prefix, prefix, self.store.url)
        path = f"{API_PREFIX}/topics/{quote(self.name, safe='')}/keys"
        return list(self.store.request("GET", path, params={"prefix": prefix})["keys"])

    def watch(self, prefix: str = "/", *, replay: bool = True) -> RestWatch:
        """Changes of keys under `prefix` from now on (see `RestWatch`).

        Made inside a running event loop, the stream connects at once; otherwise at the
        first ``anext``. `replay` reports the current keys again after a reconnection.
        """
        prefix = _check(check_prefix, prefix, self.store.url)
        return RestWatch(self.store, self.name, prefix, replay=replay)


class RestWatch:
    """``async for change in watch`` yields `KeyChanged` events until `close()`.

    The server-sent event stream is read by a task of the event loop the watch runs in; it
    reconnects with exponential backoff when the connection drops or the node refuses or
    goes away, and logs it. Changes not yet read are coalesced per key (the newest kept), as
    by a node's own `wmds.aio.Watch`. Iteration ends only when the watch is closed (or its
    store is); it never raises anything else into the consumer.
    """

    def __init__(
        self,
        store: RestStore,
        topic: str,
        prefix: str,
        *,
        replay: bool = True,
        maxsize: int = WATCH_MAXSIZE,
    ) -> None:
        self.store = store
        self.topic = topic
        self.prefix = prefix
        self.replay = replay
        self.maxsize = maxsize
        self.reconnects = 0  # times the stream was connected again after a drop
        self.dropped = 0  # changes lost because `maxsize` keys were waiting
        self.last_error = ""  # why the stream last dropped ("" while it never did)
        self._pending: dict[str, KeyChanged] = {}
        self._live: set[str] = set()  # keys last reported with a live value
        self._closed = False
        self._loop: asyncio.AbstractEventLoop | None = None
        self._task: asyncio.Task[None] | None = None
        self._ready: asyncio.Event | None = None
        self._connected: asyncio.Event | None = None
        store._opened(self)
        with contextlib.suppress(RuntimeError):
            self._start(asyncio.get_running_loop())

    def __repr__(self) -> str:
        return f"RestWatch({self.store.url!r}, {self.topic!r}, {self.prefix!r})"

    @property
    def closed(self) -> bool:
        return self._closed

    @property
    def connected(self) -> bool:
        """True while the event stream is open."""
        return self._connected is not None and self._connected.is_set()

    async def wait_connected(self, timeout: float | None = None) -> bool:
        """Wait until the stream is open (changes from then on are seen); False on timeout."""
        if self._task is None and not self._closed:
            self._start(asyncio.get_running_loop())
        if self._closed or self._connected is None:
            return False
        try:
            await asyncio.wait_for(self._connected.wait(), timeout)
        except TimeoutError:
            return False
        return not self._closed

    def _start(self, loop: asyncio.AbstractEventLoop) -> None:
        if self._closed or self._task is not None:
            return
        self._loop = loop
        self._ready = asyncio.Event()
        self._connected = asyncio.Event()
        self._task = loop.create_task(self._run(), name=f"wmds-rest-watch {self.topic}")

    # -- the consumer's side ------------------------------------------------------------

    def __aiter__(self) -> RestWatch:
        return self

    async def __anext__(self) -> KeyChanged:
        if self._task is None and not self._closed:
            self._start(asyncio.get_running_loop())
        while True:
            if self._closed:
                raise StopAsyncIteration
            if self._pending:
                key = next(iter(self._pending))
                return self._pending.pop(key)
            assert self._ready is not None
            self._ready.clear()
            await self._ready.wait()

    def close(self) -> None:
        """Stop watching now (callable from any thread); changes still waiting are dropped."""
        if self._closed:
            return
        self._closed = True
        self._pending.clear()
        self.store._closed_watch(self)
        loop = self._loop
        if loop is None or loop.is_closed():
            return
        try:
            running = asyncio.get_running_loop()
        except RuntimeError:
            running = None
        if running is loop:
            self._stop()
        else:
            with contextlib.suppress(RuntimeError):  # the loop just closed
                loop.call_soon_threadsafe(self._stop)

    def _stop(self) -> None:
        if self._task is not None:
            self._task.cancel()
        if self._ready is not None:
            self._ready.set()
        if self._connected is not None:
            self._connected.set()  # wakes `wait_connected`, which then answers False

    async def aclose(self) -> None:
        self.close()

    async def __aenter__(self) -> RestWatch:
        return self

    async def __aexit__(self, *exc: object) -> None:
        self.close()

    # -- the stream's side --------------------------------------------------------------

    def _push(self, change: KeyChanged) -> None:
        if self._closed:
            return
        entry = change.entry
        if entry is not None and not entry.deleted:
            self._live.add(change.key)
        else:
            self._live.discard(change.key)
        pending = self._pending
        if change.key in pending:
            del pending[change.key]
        elif len(pending) >= self.maxsize:
            del pending[next(iter(pending))]
            self.dropped += 1
        pending[change.key] = change
        assert self._ready is not None
        self._ready.set()

    async def _run(self) -> None:
        store = self.store
        path = f"{API_PREFIX}/topics/{quote(self.topic, safe='')}/watch"
        low, high = store.backoff
        delay = low
        failures = 0
        timeout = httpx.Timeout(store.timeout, read=store.read_timeout)
        assert self._connected is not None
        try:
            async with httpx.AsyncClient(
                base_url=store.url, timeout=timeout, headers=store.headers,
                verify=store.ssl_context,
            ) as http:  # fmt: skip
                while not self._closed:
                    try:
                        async with http.stream(
                            "GET", path, params={"prefix": self.prefix}
                        ) as response:
                            if response.status_code >= 400:
                                await response.aread()
                                raise store.refusal(response)
                            if failures:
                                self.reconnects += 1
                                log.warning(
                                    "watch %s %s at %s: reconnected after %d attempt(s)",
                                    self.topic, self.prefix, store.url, failures,
                                )  # fmt: skip
                            self._connected.set()
                            if failures and self.replay:
                                await self._catch_up(http)
                            failures, delay = 0, low
                            problem = "the node ended the stream"
                            async for event in _sse_events(response.aiter_lines()):
                                if "closed" in event and "topic" not in event:
                                    problem = f"the node closed the stream: {event['closed']}"
                                    break
                                store.remember_writers(event)
                                change = change_from_json(event)
                                if event.get("value_omitted"):
                                    change = await self._complete(http, change)
                                if change is not None:
                                    self._push(change)
                    except asyncio.CancelledError:
                        raise
                    except RestStoreError as exc:
                        problem = str(exc)
                    except httpx.HTTPError as exc:
                        problem = str(_transport_error(exc, store.url))
                    except (ValueError, KeyError, TypeError) as exc:
                        problem = f"the node sent an event that cannot be read ({exc!r})"
                    self._connected.clear()
                    if self._closed:
                        break
                    self.last_error = problem
                    failures += 1
                    level = logging.WARNING if failures == 1 else logging.INFO
                    log.log(
                        level,
                        "watch %s %s at %s dropped: %s; reconnecting in %.2f s (attempt %d)",
                        self.topic, self.prefix, store.url, problem, delay, failures,
                    )  # fmt: skip
                    await asyncio.sleep(delay)
                    delay = min(high, delay * 2)
        except asyncio.CancelledError:
            pass
        except Exception:  # a bug here must not hang the consumer: end the watch, loudly
            log.exception("watch %s %s at %s failed", self.topic, self.prefix, store.url)
            self.close()
            self._stop()

    async def _complete(self, http: httpx.AsyncClient, change: KeyChanged) -> KeyChanged | None:
        """A change the node sent without its values, with them: the item as a GET reads it
        now (None when it is gone meanwhile: the stream brings its deletion)."""
        got = await http.get(item_path(self.topic, change.key))
        if got.status_code == 404:
            return None
        if got.status_code >= 400:
            raise self.store.refusal(got)
        item = got.json()
        self.store.remember_writers(item)
        return KeyChanged(self.topic, change.key, entry_from_json(item), change.local)

    async def _catch_up(self, http: httpx.AsyncClient) -> None:
        """After a reconnection: report every key under the prefix as it is now, and the
        keys seen live before that are gone (``entry=None``)."""
        keys_path = f"{API_PREFIX}/topics/{quote(self.topic, safe='')}/keys"
        response = await http.get(keys_path, params={"prefix": self.prefix})
        if response.status_code >= 400:
            raise self.store.refusal(response)
        keys = list(response.json()["keys"])
        for key in keys:
            if key in self._pending:
                continue  # a newer change came on the stream already
            got = await http.get(item_path(self.topic, key))
            if got.status_code == 404:
                continue
            if got.status_code >= 400:
                raise self.store.refusal(got)
            item = got.json()
            self.store.remember_writers(item)
            self._push(KeyChanged(self.topic, key, entry_from_json(item), False))
        for key in sorted(self._live - set(keys)):
            if key not in self._pending:
                self._push(KeyChanged(self.topic, key, None, False))
