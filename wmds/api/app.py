"""`create_app(node)`: the FastAPI application of the REST API over one live node.

It owns the routes under ``/api/v1``, the mapping of the core's errors to 4xx answers with a
JSON body ``{"error": "..."}``, the request body size limit, and the server-sent-events watch
stream. It reads and writes only the node's local store, through the node's local API
(`wmds.aio.Node`); route handlers run in the node's event loop, where `wmds.api.server`
serves the app.

This module deliberately does not use ``from __future__ import annotations``: FastAPI reads
the route signatures' annotations at runtime.
"""

import asyncio
import json
from collections.abc import AsyncIterator, Mapping
from typing import Annotated, Any

from fastapi import Body, FastAPI, Header, Path, Query, Request, Response
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse, StreamingResponse
from starlette.exceptions import HTTPException
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from wmds.aio import Node, PeerStatus, TopicHandle, Watch
from wmds.api.context_token import (
    HEADER,
    TOKEN_MAX,
    ContextTokenError,
    context_token,
    parse_context_token,
)
from wmds.api.models import (
    TOPIC_PATTERN,
    ErrorBody,
    ItemBody,
    KeysBody,
    NodeInfo,
    SubscribeBody,
    TopicsBody,
    WatchEvent,
)
from wmds.api.paths import API_PREFIX, KEEPALIVE_S
from wmds.api.values import from_json, to_json
from wmds.core.errors import (
    ContextError,
    LimitError,
    NotSubscribedError,
    ValidationError,
    WmdsError,
)
from wmds.core.events import KeyChanged
from wmds.core.ids import (
    KEY_DEPTH_MAX,
    KEY_MAX,
    TOPIC_MAX,
    check_key,
    check_prefix,
    check_topic,
)
from wmds.core.record import Entry, Record
from wmds.core.vclock import VersionVector
from wmds.security.seal import INSECURE_WARNING

BODY_LIMIT = 12 * 1024 * 1024  # bytes: a 4 MiB value of bytes in base64, with room to spare

DESCRIPTION = """\
The local store of one WMDS node. Every read and write works on this node's own replica;
replication to the team happens in the background.

* **Keys** are tree paths such as `/nodes/o1/location`. In item URLs the key is written
  *without its leading slash*: `/api/v1/topics/team/items/nodes/o1/location` names key
  `/nodes/o1/location` of topic `team`. Key segments hold letters, digits and `._:@+=~-`;
  percent-encode segments that are exactly `.` or `..` (`%2E`), or HTTP clients drop them.
* **Values** are JSON objects. Bytes inside a value travel as `{"$bytes": "<base64>"}`
  (standard alphabet, padded) in both directions, so `$bytes` is a reserved field name.
* **Concurrent writes** are kept as siblings: every read returns the winner (`value`, `dot`)
  and all versions held (`siblings`).
* **Contexts**: a read returns the causal context of what it saw, as the response header
  `WM-Context` and the body field `context` (an opaque, URL-safe token, bound to its item).
  Send it back with the write you made from that read (`PUT` or `DELETE`, header
  `WM-Context`): the write supersedes exactly the versions you read, and any version written
  meanwhile stays as a sibling, so no edit is lost unseen. The answer of a write is the item
  as it now stands, and `written`, the dot of the version it wrote: more than one sibling
  means someone else changed it meanwhile. A `404`
  for a key carries the context too (of its tombstones, or empty), so that a write after it
  keeps a concurrent one. A write without the header is *blind*: it supersedes every version
  this node holds (right for values that depend on nothing read, such as a position).
* **Errors** are 4xx answers with a body `{"error": "what is wrong"}`; a malformed or
  foreign `WM-Context` is a `400`.
"""


# -- conversion of the node's state ----------------------------------------------------------


def dot_text(record: Record) -> str:
    return f"{record.dot[0]}:{record.dot[1]}"


def sibling_json(record: Record) -> dict[str, Any]:
    value = None if record.value is None else to_json(record.value)
    return {"value": value, "dot": dot_text(record), "tombstone": record.value is None}


def token_of(topic: str, key: str, entry: Entry | None) -> str:
    """The `WM-Context` token of a read of `key` that returned `entry` (None: nothing)."""
    return context_token(topic, key, entry.context if entry is not None else VersionVector())


def item_json(entry: Entry) -> dict[str, Any]:
    winner = entry.versions[0]
    return {
        "topic": entry.topic,
        "key": entry.key,
        "value": None if winner.value is None else to_json(winner.value),
        "dot": dot_text(winner),
        "tombstone": winner.value is None,
        "siblings": [sibling_json(version) for version in entry.versions],
        "context": token_of(entry.topic, entry.key, entry),
    }


def change_json(change: KeyChanged) -> dict[str, Any]:
    entry = change.entry
    versions = entry.versions if entry is not None else ()
    winner = versions[0] if versions else None
    return {
        "topic": change.topic,
        "key": change.key,
        "value": None if winner is None or winner.value is None else to_json(winner.value),
        "dot": None if winner is None else dot_text(winner),
        "deleted": all(version.value is None for version in versions),
        "siblings": [sibling_json(version) for version in versions],
        "local": bool(change.local),
        "context": token_of(change.topic, change.key, entry),
    }


def plain(item: Any) -> Any:
    """Counters and the like as JSON-ready data (mappings, sequences, numbers, text)."""
    if isinstance(item, Mapping):
        return {str(name): plain(element) for name, element in item.items()}
    if isinstance(item, list | tuple | set | frozenset):
        return [plain(element) for element in item]
    if item is None or isinstance(item, bool | int | str):
        return item
    if isinstance(item, float):
        return item if item == item and abs(item) != float("inf") else None
    return str(item)


def peer_json(peer: PeerStatus) -> dict[str, Any]:
    host, port = peer.address
    return {
        "id": peer.node_id,
        "name": peer.name,
        "role": peer.role,
        "address": f"{host}:{port}",
        "last_heard_s": max(0.0, float(peer.last_heard_s)),
        "sync": {
            topic: {"caught_up": state.caught_up, "behind": max(0, state.behind)}
            for topic, state in peer.sync.items()
        },
    }


def security_line(node: Node) -> str:
    """The status line of the node's sealer (`wmds.security`): loud when insecure."""
    if node.insecure:
        return INSECURE_WARNING
    status = getattr(node.sealer, "status", None)
    return status if isinstance(status, str) and status else "sealed with the team key"


# -- errors ----------------------------------------------------------------------------------


def error(status: int, message: str, headers: Mapping[str, str] | None = None) -> JSONResponse:
    return JSONResponse({"error": message}, status_code=status, headers=dict(headers or {}))


def _validation_message(exc: RequestValidationError) -> str:
    parts = []
    for problem in exc.errors():
        location = [str(part) for part in problem.get("loc", ())]
        where = location[0] if location else "request"
        if where == "body" and problem.get("type") == "json_invalid":
            detail = problem.get("ctx", {}).get("error", "")
            parts.append(f"request body is not valid JSON{': ' + detail if detail else ''}")
            continue
        if where == "body" and len(location) == 1 and problem.get("type") == "dict_type":
            parts.append("request body must be a JSON object")
            continue
        if where == "body" and problem.get("type") == "missing" and len(location) == 1:
            parts.append("request body is missing (send a JSON object)")
            continue
        name = ".".join(location[1:]) or where
        if problem.get("type") == "missing":
            parts.append(f"{where} field {name!r} is missing")
            continue
        if location[-1:] == ["topic"]:
            try:
                check_topic(problem.get("input"))
            except ValidationError as invalid:
                parts.append(str(invalid))
                continue
        parts.append(f"{where} {name}: {problem.get('msg', 'is not valid')}")
    return "; ".join(parts) or "the request is not valid"


def install_error_handlers(app: FastAPI) -> None:
    async def on_request_validation(request: Request, exc: Exception) -> JSONResponse:
        assert isinstance(exc, RequestValidationError)
        return error(422, _validation_message(exc))

    async def on_http(request: Request, exc: Exception) -> JSONResponse:
        assert isinstance(exc, HTTPException)
        message = str(exc.detail)
        if exc.status_code == 400 and message == "There was an error parsing the body":
            # FastAPI's answer to a body that is not even text (not UTF-8): 422, as for JSON.
            return error(422, "request body is not valid JSON (it must be UTF-8 text)")
        if exc.status_code in (404, 405) and message in ("Not Found", "Method Not Allowed"):
            message = f"{message}: {request.method} {request.url.path}"
        return error(exc.status_code, message, exc.headers)

    async def on_limit(request: Request, exc: Exception) -> JSONResponse:
        return error(413, str(exc))

    async def on_context(request: Request, exc: Exception) -> JSONResponse:
        return error(400, str(exc))

    async def on_validation(request: Request, exc: Exception) -> JSONResponse:
        return error(422, str(exc))

    async def on_not_subscribed(request: Request, exc: Exception) -> JSONResponse:
        # Reading a topic not held: it is not there (404); writing one: subscribe first (409).
        return error(409 if request.method in ("PUT", "POST") else 404, str(exc))

    async def on_wmds(request: Request, exc: Exception) -> JSONResponse:
        return error(503, f"the node cannot serve this request: {exc}")

    app.add_exception_handler(RequestValidationError, on_request_validation)
    app.add_exception_handler(HTTPException, on_http)
    app.add_exception_handler(LimitError, on_limit)
    app.add_exception_handler(ContextError, on_context)
    app.add_exception_handler(ContextTokenError, on_context)
    app.add_exception_handler(ValidationError, on_validation)
    app.add_exception_handler(NotSubscribedError, on_not_subscribed)
    app.add_exception_handler(WmdsError, on_wmds)


class BodyLimit:
    """Refuse request bodies over `limit` bytes with 413, declared or streamed."""

    def __init__(self, app: ASGIApp, limit: int = BODY_LIMIT) -> None:
        self.app = app
        self.limit = limit

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        too_large = f"request body is larger than the limit of {self.limit} bytes"
        for name, value in scope.get("headers", ()):
            if name == b"content-length":
                try:
                    declared = int(value)
                except ValueError:
                    declared = 0
                if declared > self.limit:
                    await error(413, too_large)(scope, receive, send)
                    return
        received = 0

        async def limited() -> Message:
            nonlocal received
            message = await receive()
            if message["type"] == "http.request":
                received += len(message.get("body", b""))
                if received > self.limit:
                    # Raised inside the route's body reading: FastAPI passes HTTPException on
                    # to the handler above, which answers 413.
                    raise HTTPException(413, too_large)
            return message

        await self.app(scope, limited, send)


# -- the application -------------------------------------------------------------------------

# The key and prefix grammars of `wmds.core.ids`, for the schema (the core checks them, with
# its own messages). The key pattern leaves out segments that are exactly '.' or '..': HTTP
# clients drop those from URLs unless they are percent-encoded.
_SEGMENT = r"[A-Za-z0-9._:@+=~-]"
_URL_SEGMENT = rf"(?:{_SEGMENT}*[A-Za-z0-9_:@+=~-]{_SEGMENT}*|\.{{3,}})"
KEY_PATTERN = rf"^{_URL_SEGMENT}(?:/{_URL_SEGMENT}){{0,{KEY_DEPTH_MAX - 1}}}$"
PREFIX_PATTERN = rf"^/(?:{_SEGMENT}+(?:/{_SEGMENT}+){{0,{KEY_DEPTH_MAX - 1}}}/?)?$"

TopicParam = Annotated[
    str,
    Path(
        description="A topic: lower-case letters, digits, '.', '_' and '-', starting with a"
        " letter (e.g. 'team').",
        pattern=TOPIC_PATTERN,
        max_length=TOPIC_MAX,
    ),
]
KeyParam = Annotated[
    str,
    Path(
        description="The key without its leading '/': 'nodes/o1/location' is the key"
        " '/nodes/o1/location'. Segments hold letters, digits and ._:@+=~- ; at most"
        f" {KEY_DEPTH_MAX} segments and {KEY_MAX} characters in all (with the leading '/').",
        json_schema_extra={"pattern": KEY_PATTERN, "maxLength": KEY_MAX - 1},
    ),
]
PrefixParam = Annotated[
    str,
    Query(
        description="A key subtree: '/' (everything), or a key such as '/nodes' (that key"
        " and every key under it).",
        json_schema_extra={"pattern": PREFIX_PATTERN, "maxLength": KEY_MAX},
    ),
]

TOKEN_PATTERN = r"^[A-Za-z0-9_-]+$"  # base64url without padding (wmds.api.context_token)


def _token_schema(schema: dict[str, Any]) -> None:
    """The request header's schema: a string (absent when blind), never null."""
    schema.pop("anyOf", None)
    schema.update(type="string", pattern=TOKEN_PATTERN, maxLength=TOKEN_MAX)


ContextHeader = Annotated[
    str | None,
    Header(
        alias=HEADER,
        description="The context token of the read this write was made from (the"
        f" {HEADER} header or `context` field a GET returned): the write supersedes exactly"
        " the versions that read saw. Without it the write is blind and supersedes every"
        " version this node holds.",
        json_schema_extra=_token_schema,
    ),
]
# The `WM-Context` header of an answer: the context of what it shows, for the next write.
CONTEXT_HEADERS: dict[str, Any] = {
    HEADER: {
        "description": "The context token of the item as this answer shows it (the same as"
        " the body's `context`): send it back with a write made from it.",
        "schema": {"type": "string", "pattern": TOKEN_PATTERN},
        "required": True,
    }
}

ERRORS: dict[int | str, dict[str, Any]] = {
    400: {"model": ErrorBody, "description": f"The {HEADER} token is malformed or foreign."},
    404: {"model": ErrorBody, "description": "Not found (no such key, topic or route)."},
    409: {"model": ErrorBody, "description": "The topic is not subscribed: subscribe first."},
    413: {"model": ErrorBody, "description": "The value or body is larger than allowed."},
    422: {"model": ErrorBody, "description": "A topic, key, prefix or value is not valid."},
}


def _errors(*codes: int) -> dict[int | str, dict[str, Any]]:
    return {code: ERRORS[code] for code in codes}


def _item_responses(*codes: int) -> dict[int | str, dict[str, Any]]:
    """The answers of an item route: 200 and a 404 for the key carry `WM-Context` (a 404
    for a topic not held does not, hence not required there)."""
    responses: dict[int | str, dict[str, Any]] = {200: {"headers": CONTEXT_HEADERS}}
    responses.update(_errors(*codes))
    if 404 in codes:
        optional = {HEADER: {**CONTEXT_HEADERS[HEADER], "required": False}}
        responses[404] = {**responses[404], "headers": optional}
    return responses


def create_app(
    node: Node, *, keepalive: float = KEEPALIVE_S, body_limit: int = BODY_LIMIT
) -> FastAPI:
    """The REST application over `node`; `keepalive` is the watch stream's idle period (s).

    `app.state.close_streams()` ends every open watch stream (call it before stopping the
    server, or uvicorn waits for them).
    """
    app = FastAPI(
        title="WMDS node",
        version="1",
        description=DESCRIPTION,
        responses={405: {"model": ErrorBody, "description": "Method not allowed."}},
    )
    install_error_handlers(app)
    app.add_middleware(BodyLimit, limit=body_limit)
    streams: set[Watch] = set()
    closing = asyncio.Event()

    async def close_streams() -> None:
        closing.set()
        for watch in list(streams):
            watch.close()

    app.state.node = node
    app.state.close_streams = close_streams
    app.state.streams = streams  # the watches of the open streams

    def handle(topic: str) -> TopicHandle:
        return node.topic(check_topic(topic))

    def present(topic: str, key: str) -> tuple[TopicHandle, str, Entry]:
        """The item, or a 404 that carries the context of its tombstones (or the empty one)."""
        full = check_key("/" + key)
        topic_handle = handle(topic)
        entry = topic_handle.get(full)
        if entry is None or all(version.value is None for version in entry.versions):
            raise HTTPException(
                404,
                f"key {full} is not held in topic {topic!r} (or deleted)",
                headers={HEADER: token_of(topic, full, entry)},
            )
        return topic_handle, full, entry

    def written(
        topic_handle: TopicHandle, record: Record | None, full: str, response: Response
    ) -> dict[str, Any]:
        """The answer of a write: the item as it now stands, with the context of it and the
        dot of the version `record` this request wrote (`written`)."""
        entry = topic_handle.get(full)
        if entry is None:
            if record is None:
                raise HTTPException(404, f"key {full} is not held in topic {topic_handle.name!r}")
            entry = Entry(record.topic, record.key, (record,))
        body = item_json(entry)
        body["written"] = None if record is None else dot_text(record)
        response.headers[HEADER] = body["context"]
        return body

    def topics_json() -> dict[str, Any]:
        return {"topics": sorted(node.topics), "subscribe_all": node.subscribes_all}

    @app.get(f"{API_PREFIX}/node", response_model=NodeInfo, tags=["node"])
    async def get_node() -> dict[str, Any]:
        """This node: identity, security, topics, peers with their sync state, counters."""
        peers = [peer_json(peer) for peer in node.peers()]
        return {
            "id": node.node_id,
            "name": node.name,
            "role": node.role,
            "address": "{}:{}".format(*node.unicast_address),
            "insecure": bool(node.insecure),
            "security": security_line(node),
            "topics": sorted(node.topics),
            "subscribe_all": node.subscribes_all,
            "peers": peers,
            "counters": plain(node.counters()),
        }

    @app.get(f"{API_PREFIX}/topics", response_model=TopicsBody, tags=["topics"])
    async def get_topics() -> dict[str, Any]:
        """The topics this node holds."""
        return topics_json()

    @app.get(
        f"{API_PREFIX}/topics/{{topic}}/keys",
        response_model=KeysBody,
        responses=_errors(404, 422),
        tags=["items"],
    )
    async def get_keys(topic: TopicParam, prefix: PrefixParam = "/") -> dict[str, Any]:
        """The keys of a topic holding a value (deleted keys are left out), sorted."""
        checked = check_prefix(prefix)
        return {"keys": handle(topic).keys(checked)}

    @app.get(
        f"{API_PREFIX}/topics/{{topic}}/items/{{key:path}}",
        response_model=ItemBody,
        responses=_item_responses(404, 422),
        tags=["items"],
    )
    async def get_item(topic: TopicParam, key: KeyParam, response: Response) -> dict[str, Any]:
        """The value of a key (the winner), every version held (siblings), and the context
        of this read (also as the `WM-Context` header), to send back with a write."""
        _, _, entry = present(topic, key)
        body = item_json(entry)
        response.headers[HEADER] = body["context"]
        return body

    @app.put(
        f"{API_PREFIX}/topics/{{topic}}/items/{{key:path}}",
        response_model=ItemBody,
        responses=_item_responses(400, 404, 409, 413, 422),
        tags=["items"],
    )
    async def put_item(
        topic: TopicParam,
        key: KeyParam,
        value: Annotated[
            dict[str, Any],
            Body(
                description='The new value: a JSON object (bytes as {"$bytes": "<base64>"}).',
                examples=[{"x": 1.5, "y": -3.0, "label": "door"}],
            ),
        ],
        response: Response,
        wm_context: ContextHeader = None,
    ) -> dict[str, Any]:
        """Write a value. With `WM-Context` it supersedes exactly the versions that read saw;
        without, every version this node holds. The answer is the item as it now stands:
        more than one sibling means someone changed it meanwhile (both are kept)."""
        full = check_key("/" + key)
        context = parse_context_token(topic, full, wm_context) if wm_context is not None else None
        topic_handle = handle(topic)
        record = topic_handle.put(full, from_json(value), context)
        return written(topic_handle, record, full, response)

    @app.delete(
        f"{API_PREFIX}/topics/{{topic}}/items/{{key:path}}",
        response_model=ItemBody,
        responses=_item_responses(400, 404, 422),
        tags=["items"],
    )
    async def delete_item(
        topic: TopicParam, key: KeyParam, response: Response, wm_context: ContextHeader = None
    ) -> dict[str, Any]:
        """Delete a key (write a tombstone); answers the key's versions after the delete.
        With `WM-Context` the tombstone supersedes exactly the versions that read saw (a
        version written meanwhile stays live), and the key need not be held here."""
        full = check_key("/" + key)
        if wm_context is None:
            topic_handle, full, _ = present(topic, key)
            return written(topic_handle, topic_handle.delete(full), full, response)
        context = parse_context_token(topic, full, wm_context)
        topic_handle = handle(topic)
        return written(topic_handle, topic_handle.delete(full, context), full, response)

    @app.get(
        f"{API_PREFIX}/topics/{{topic}}/watch",
        response_class=StreamingResponse,
        responses={
            200: {
                "description": "A server-sent event stream: one `data: <json>` event per"
                " change of a key under the prefix (the JSON is a WatchEvent), and a comment"
                f" line every {keepalive:g} s while idle. It ends when the client leaves or"
                " the node stops. Changes to one key not yet sent are coalesced.",
                "content": {
                    "text/event-stream": {
                        "schema": {"type": "string"},
                        "x-event-schema": {"$ref": "#/components/schemas/WatchEvent"},
                    }
                },
            },
            **_errors(404, 422),
        },
        tags=["items"],
    )
    async def watch(topic: TopicParam, prefix: PrefixParam = "/") -> StreamingResponse:
        """Stream the changes of a topic's keys under a prefix, from now on."""
        checked = check_prefix(prefix)
        changes = handle(topic).watch(checked)
        streams.add(changes)
        return StreamingResponse(
            _events(changes, keepalive, closing, streams),
            media_type="text/event-stream",
            headers={"Cache-Control": "no-cache", "X-Accel-Buffering": "no"},
        )

    @app.post(
        f"{API_PREFIX}/subscriptions",
        response_model=TopicsBody,
        responses=_errors(413, 422),
        tags=["topics"],
    )
    async def subscribe(body: SubscribeBody) -> dict[str, Any]:
        """Subscribe to a topic: this node stores and relays it from now on."""
        node.subscribe(check_topic(body.topic))
        return topics_json()

    @app.delete(
        f"{API_PREFIX}/subscriptions/{{topic}}",
        response_model=TopicsBody,
        responses=_errors(404, 422),
        tags=["topics"],
    )
    async def unsubscribe(topic: TopicParam) -> dict[str, Any]:
        """Unsubscribe from a topic: its local data is dropped."""
        check_topic(topic)
        if topic not in set(node.topics):
            raise HTTPException(404, f"topic {topic!r} is not subscribed")
        node.unsubscribe(topic)
        return topics_json()

    # WatchEvent is only referenced by the event-stream description: add it to the schema.
    original_openapi = app.openapi

    def openapi() -> dict[str, Any]:
        if app.openapi_schema is None:
            schema = original_openapi()
            components = schema.setdefault("components", {}).setdefault("schemas", {})
            event = WatchEvent.model_json_schema(ref_template="#/components/schemas/{model}")
            for name, definition in event.pop("$defs", {}).items():
                components.setdefault(name, definition)
            components.setdefault("WatchEvent", event)
            app.openapi_schema = schema
        return app.openapi_schema

    app.openapi = openapi  # type: ignore[method-assign]
    return app


async def _events(
    changes: Watch, keepalive: float, closing: asyncio.Event, streams: set[Watch]
) -> AsyncIterator[str]:
    """The SSE text of a watch: a first comment, then events and keep-alive comments.

    The next change is awaited in a task that survives keep-alive timeouts (cancelling it
    could end an async-generator watch), and the stream ends when `closing` is set.
    """
    pending: asyncio.Future[Any] | None = None
    stop = asyncio.ensure_future(closing.wait())
    try:
        yield ": watching\n\n"
        while True:
            if pending is None:
                pending = asyncio.ensure_future(anext(changes))
            done, _ = await asyncio.wait(
                {pending, stop}, timeout=keepalive, return_when=asyncio.FIRST_COMPLETED
            )
            if pending in done:
                finished, pending = pending, None
                try:
                    change = finished.result()
                except StopAsyncIteration:
                    return
                data = json.dumps(change_json(change), separators=(",", ":"), allow_nan=False)
                yield f"data: {data}\n\n"
            elif stop in done:
                return
            else:
                yield ": keep-alive\n\n"
    finally:
        stop.cancel()
        if pending is not None:
            pending.cancel()
        streams.discard(changes)
        changes.close()
