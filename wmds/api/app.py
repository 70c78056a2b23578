"""`create_app(node, token=...)`: the FastAPI application of the REST API over one live node.

It owns the routes under ``/api/v1``, the bearer-token check of every request but
``/openapi.json`` (`wmds.api.auth`), the mapping of the core's errors to 4xx answers with a
JSON body ``{"error": "..."}``, the request body size limit and the parsing of JSON bodies
(too deep, or numbers too large: a one-line 422, never a 500), and the server-sent-events
watch streams (`wmds.api.watches`: capped, serialised once, large values as notices, slow
readers closed). It reads and writes only the node's local store, through the node's local
API (`wmds.aio.Node`); route handlers run in the node's event loop, where `wmds.api.server`
serves the app.

This module deliberately does not use ``from __future__ import annotations``: FastAPI reads
the route signatures' annotations at runtime.
"""

import asyncio
import json
from collections.abc import Callable, Coroutine, Mapping
from typing import Annotated, Any

from fastapi import Body, FastAPI, Header, Path, Query, Request, Response
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from fastapi.routing import APIRoute
from starlette.exceptions import HTTPException
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from wmds.aio import Node, PeerStatus, TopicHandle
from wmds.api.auth import SCHEME, check_authorization
from wmds.api.context_token import (
    HEADER,
    TOKEN_MAX,
    ContextTokenError,
    parse_context_token,
)
from wmds.api.convert import Writers, dot_text, item_json, token_of, unknown_writer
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
from wmds.api.values import SCHEMA_COMPONENTS as VALUE_SCHEMA_COMPONENTS
from wmds.api.values import from_json
from wmds.api.watches import (
    CLOSE_GRACE_S,
    STREAM_BYTES_MAX,
    STREAM_PENDING_MAX,
    VALUE_INLINE_MAX,
    WATCH_STREAMS_MAX,
    EventQueue,
    TooManyStreams,
    WatchHub,
    stream_events,
)
from wmds.core.errors import (
    ContextError,
    LimitError,
    NotSubscribedError,
    UnauthorizedError,
    ValidationError,
    WmdsError,
)
from wmds.core.ids import (
    KEY_DEPTH_MAX,
    KEY_MAX,
    TOPIC_MAX,
    VALUE_DEPTH_MAX,
    check_key,
    check_prefix,
    check_topic,
)
from wmds.core.record import Entry, Record
from wmds.security.seal import INSECURE_WARNING

BODY_LIMIT = 12 * 1024 * 1024  # bytes: a 4 MiB value of bytes in base64, with room to spare
OFFLOAD_BYTES = 256 * 1024  # bodies larger than this are parsed and decoded in a thread

DESCRIPTION = f"""\
The local store of one WMDS node. Every read and write works on this node's own replica;
replication to the team happens in the background.

* **Authentication**: every request but `/openapi.json` carries the node's token,
  `Authorization: Bearer TOKEN`; the token is the field `token` of `node.json` in the
  node's data directory (mode 0600: readable by the user who runs the node). Without it, or
  with another, the answer is a `401`. A node serving on a loopback address also refuses
  (`421`) a request whose `Host` header is not `localhost`, `127.x.y.z` or `[::1]` (with or
  without a port), so a web page cannot reach it through DNS rebinding.
* **Keys** are tree paths such as `/nodes/o1/location`. In item URLs the key is written
  *without its leading slash*: `/api/v1/topics/team/items/nodes/o1/location` names key
  `/nodes/o1/location` of topic `team`. Key segments hold letters, digits and `._:@+=~-`;
  percent-encode segments that are exactly `.` or `..` (`%2E`), or HTTP clients drop them.
* **Values** are JSON objects. Bytes inside a value travel as `{{"$bytes": "<base64>"}}`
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
* **Watches** are server-sent event streams, at most {WATCH_STREAMS_MAX} open per node (then
  `429`). An event whose values encode to more than {VALUE_INLINE_MAX} bytes comes without
  them (`value_omitted: true`, values null): GET the item. A client that reads too slowly
  (more than {STREAM_PENDING_MAX} keys or {STREAM_BYTES_MAX // 1048576} MiB waiting for it)
  gets a last `event: closed` whose data `{{"closed": "why"}}` says so, and the stream ends:
  reconnect, and read the keys again for what was missed. The answer of a write leaves such
  large values out in the same way (`value_omitted`): its client has them.
* **Errors** are 4xx answers with a body `{{"error": "what is wrong"}}`; a malformed or
  foreign `WM-Context` is a `400`. A JSON body nested deeper than the values allow, or with
  a number that no 64-bit integer or float holds (`1e400`, a 5000-digit integer), is a
  `422` saying so.
"""


# -- conversion of the node's state ----------------------------------------------------------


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


def member_json(node: Node) -> dict[str, Any] | None:
    """The member a node runs as (`NodeInfo.member`), or None in the development mode."""
    member = node.member
    if member is None:
        return None
    policy = node.policy
    return {
        "id": member.id,
        "name": member.name,
        "role": member.role,
        "robot": member.robot,
        "team": policy.team if policy is not None else "",
    }


def writer_lookup(node: Node) -> Writers:
    """The writer of a dot's origin as the node knows it: verified from the member's
    certificate, else (the development mode, or a certificate not held yet) the node id
    with the name and role the writer announced, ``"verified": false``."""

    def writer(origin: str) -> dict[str, Any]:
        member = node.writer(origin)
        if member is not None:
            return {"id": member.id, "name": member.name, "role": member.role, "verified": True}
        found = unknown_writer(origin)
        if found["id"] == node.node_id:
            found.update(name=node.name, role=node.role)
        else:
            for peer in node.replica.peers():
                if peer.node_id == found["id"]:
                    found.update(name=peer.name, role=peer.role)
                    break
        return found

    return writer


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

    async def on_unauthorized(request: Request, exc: Exception) -> JSONResponse:
        return error(403, f"not allowed: {exc}")

    async def on_wmds(request: Request, exc: Exception) -> JSONResponse:
        return error(503, f"the node cannot serve this request: {exc}")

    app.add_exception_handler(RequestValidationError, on_request_validation)
    app.add_exception_handler(HTTPException, on_http)
    app.add_exception_handler(LimitError, on_limit)
    app.add_exception_handler(ContextError, on_context)
    app.add_exception_handler(ContextTokenError, on_context)
    app.add_exception_handler(ValidationError, on_validation)
    app.add_exception_handler(NotSubscribedError, on_not_subscribed)
    app.add_exception_handler(UnauthorizedError, on_unauthorized)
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


OPEN_PATHS = frozenset({"/openapi.json"})  # the only paths served without the token


class TokenGuard:
    """Refuse (401, one line) every request but `OPEN_PATHS` that does not carry `token` as
    ``Authorization: Bearer TOKEN`` (compared in constant time)."""

    def __init__(self, app: ASGIApp, token: str) -> None:
        if not token:
            raise ValueError("the REST app needs a token (wmds.api.auth.new_token())")
        self.app = app
        self.token = token.encode("ascii")

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http" or scope.get("path") in OPEN_PATHS:
            await self.app(scope, receive, send)
            return
        header = None
        for name, value in scope.get("headers", ()):
            if name == b"authorization":
                header = value
                break
        problem = check_authorization(header, self.token)
        if problem is None:
            await self.app(scope, receive, send)
            return
        refusal = error(401, problem, {"WWW-Authenticate": SCHEME})
        await refusal(scope, receive, send)


# -- JSON bodies -------------------------------------------------------------------------------


def _finite_float(text: str) -> float:
    number = float(text)
    if number in (float("inf"), float("-inf")):
        raise JsonBodyError(
            f"request body holds the number {_excerpt(text)}, beyond the range of a 64-bit"
            " float (about 1.8e308)"
        )
    return number


def _no_constant(text: str) -> float:
    raise JsonBodyError(
        f"request body holds {text}, which is not a finite number (JSON has no NaN/Infinity)"
    )


def _excerpt(text: str) -> str:
    return text if len(text) <= 24 else f"{text[:12]}...{text[-6:]} ({len(text)} characters)"


class JsonBodyError(ValueError):
    """A request body that is not JSON the node can hold (one line)."""


def parse_json_body(raw: bytes) -> Any:
    """A request body as JSON, or `JsonBodyError` saying what is wrong in one line: not
    UTF-8, nested too deep for the parser, an integer too long to convert, a number beyond
    a float's range, NaN or Infinity. (Syntax errors are `json.JSONDecodeError`.)"""
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError:
        raise JsonBodyError("request body is not valid JSON (it must be UTF-8 text)") from None
    try:
        return json.loads(text, parse_float=_finite_float, parse_constant=_no_constant)
    except RecursionError:
        raise JsonBodyError(
            f"request body is nested too deep (values hold at most {VALUE_DEPTH_MAX} levels"
            " of objects and lists)"
        ) from None
    except json.JSONDecodeError:
        raise
    except JsonBodyError:
        raise
    except ValueError as exc:  # Python refuses integers of more than 4300 digits
        if "digits" in str(exc):
            raise JsonBodyError(
                "request body holds an integer too long to read (more than 4300 digits);"
                " values hold integers of at most 64 bits"
            ) from None
        raise JsonBodyError(f"request body is not valid JSON ({exc})") from None


class _JsonRequest(Request):
    async def json(self) -> Any:
        if not hasattr(self, "_json"):
            body = await self.body()
            try:
                if len(body) > OFFLOAD_BYTES:  # parsed in a thread: the loop goes on meanwhile
                    self._json = await asyncio.to_thread(parse_json_body, body)
                else:
                    self._json = parse_json_body(body)
            except JsonBodyError as exc:
                raise HTTPException(422, str(exc)) from None
        return self._json


class JsonRoute(APIRoute):
    """Routes whose JSON bodies `parse_json_body` reads (clear 422s, never a 500)."""

    def get_route_handler(self) -> Callable[[Request], Coroutine[Any, Any, Response]]:
        handler = super().get_route_handler()

        async def route(request: Request) -> Response:
            return await handler(_JsonRequest(request.scope, request.receive))

        return route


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
    403: {
        "model": ErrorBody,
        "description": "This node's member may not make this write (the team rule is named).",
    },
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
    node: Node,
    *,
    token: str,
    keepalive: float = KEEPALIVE_S,
    body_limit: int = BODY_LIMIT,
    watch_streams_max: int = WATCH_STREAMS_MAX,
    watch_pending_max: int = STREAM_PENDING_MAX,
    watch_bytes_max: int = STREAM_BYTES_MAX,
    value_inline_max: int = VALUE_INLINE_MAX,
    close_grace: float = CLOSE_GRACE_S,
) -> FastAPI:
    """The REST application over `node`, for clients that hold `token` (see `wmds.api.auth`).

    `keepalive` is the watch stream's idle period (s); the ``watch_*``, `value_inline_max`
    and `close_grace` bounds are those of `wmds.api.watches.WatchHub` (tests make them
    small). `app.state.close_streams()` ends every open watch stream with a final event
    (call it before stopping the server, or uvicorn waits for them); `app.state.watches`
    is the `WatchHub`.
    """
    app = FastAPI(
        title="WMDS node",
        version="1",
        description=DESCRIPTION,
        responses={
            401: {"model": ErrorBody, "description": "No token, or not this node's token."},
            405: {"model": ErrorBody, "description": "Method not allowed."},
        },
    )
    app.router.route_class = JsonRoute
    install_error_handlers(app)
    app.add_middleware(BodyLimit, limit=body_limit)
    app.add_middleware(TokenGuard, token=token)  # outermost: nothing is read before it
    hub = WatchHub(
        node,
        streams_max=watch_streams_max,
        pending_max=watch_pending_max,
        bytes_max=watch_bytes_max,
        inline_max=value_inline_max,
        close_grace=close_grace,
        writers=writer_lookup(node),
    )
    writers = hub.writers

    async def close_streams() -> None:
        hub.close_all("the node is stopping")

    app.state.node = node
    app.state.watches = hub
    app.state.close_streams = close_streams
    app.state.streams = hub.streams  # the open streams
    app.state.server_stats = None  # set by wmds.api.server.RestServer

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
        body = item_json(entry, omit_over=value_inline_max, writers=writers)
        body["written"] = None if record is None else dot_text(record)
        response.headers[HEADER] = body["context"]
        return body

    def topics_json() -> dict[str, Any]:
        return {"topics": sorted(node.topics), "subscribe_all": node.subscribes_all}

    def rest_json() -> dict[str, Any]:
        stats = app.state.server_stats
        served = stats.as_json() if stats is not None else {}
        return {"address": "", "loopback": True, **hub.status(), **served}

    @app.get(f"{API_PREFIX}/node", response_model=NodeInfo, tags=["node"])
    async def get_node() -> dict[str, Any]:
        """This node: identity, security, topics, peers with their sync state, counters, and
        its REST server (address, watch streams, connections, event-loop stalls)."""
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
            "member": member_json(node),
            "trust": node.trust,
            "counters": plain(node.counters()),
            "rest": rest_json(),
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
        body = item_json(entry, writers=writers)
        response.headers[HEADER] = body["context"]
        return body

    @app.put(
        f"{API_PREFIX}/topics/{{topic}}/items/{{key:path}}",
        response_model=ItemBody,
        responses=_item_responses(400, 403, 404, 409, 413, 422),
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
        request: Request,
        wm_context: ContextHeader = None,
    ) -> dict[str, Any]:
        """Write a value. With `WM-Context` it supersedes exactly the versions that read saw;
        without, every version this node holds. The answer is the item as it now stands:
        more than one sibling means someone changed it meanwhile (both are kept)."""
        full = check_key("/" + key)
        context = parse_context_token(topic, full, wm_context) if wm_context is not None else None
        topic_handle = handle(topic)
        if int(request.headers.get("content-length") or 0) > OFFLOAD_BYTES:
            decoded = await asyncio.to_thread(from_json, value)  # base64: keep the loop free
        else:
            decoded = from_json(value)
        record = topic_handle.put(full, decoded, context)
        return written(topic_handle, record, full, response)

    @app.delete(
        f"{API_PREFIX}/topics/{{topic}}/items/{{key:path}}",
        response_model=ItemBody,
        responses=_item_responses(400, 403, 404, 422),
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
        response_class=EventStreamResponse,
        status_code=200,
        responses={
            200: {
                "description": "A server-sent event stream: one `data: <json>` event per"
                " change of a key under the prefix (the JSON is a WatchEvent), and a comment"
                f" line every {keepalive:g} s while idle. Changes to one key not yet sent are"
                " coalesced. An event whose values encode to more than"
                f" {value_inline_max} bytes has `value_omitted` true and null values: GET the"
                " item. The stream ends when the client leaves, or with a last event"
                ' `event: closed` whose data is `{"closed": "why"}` when the node closes'
                " it: the client read too slowly (more than"
                f" {watch_pending_max} keys waiting for it), changes were lost, or the node"
                " is stopping. Reconnect, and read the keys again for what was missed.",
                "content": {
                    "text/event-stream": {
                        "schema": {"type": "string"},
                        "x-event-schema": {"$ref": "#/components/schemas/WatchEvent"},
                    }
                },
            },
            **_errors(404, 422),
            429: {
                "model": ErrorBody,
                "description": f"This node serves {watch_streams_max} watch streams already.",
            },
        },
        tags=["items"],
    )
    async def watch(topic: TopicParam, prefix: PrefixParam = "/") -> Response:
        """Stream the changes of a topic's keys under a prefix, from now on."""
        checked = check_prefix(prefix)
        check_topic(topic)
        if not node.subscribes_all and topic not in set(node.topics):
            handle(topic).keys("/")  # raises NotSubscribedError, naming the topics held
        try:
            stream = hub.open(topic, checked)
        except TooManyStreams as exc:
            raise HTTPException(503 if hub.stopping else 429, str(exc)) from None
        return EventStreamResponse(hub, stream, keepalive)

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
            components.update(VALUE_SCHEMA_COMPONENTS)
            put = schema["paths"][f"{API_PREFIX}/topics/{{topic}}/items/{{key}}"]["put"]
            body = put["requestBody"]["content"]["application/json"]["schema"]
            body.pop("additionalProperties", None)
            body.update({"$ref": "#/components/schemas/Value"})
            schema["components"]["securitySchemes"] = {
                "nodeToken": {
                    "type": "http",
                    "scheme": "bearer",
                    "description": "The node's token: the field `token` of node.json in"
                    " its data directory.",
                }
            }
            schema["security"] = [{"nodeToken": []}]
            for path in schema.get("paths", {}).values():  # errors are JSON, on any route
                for operation in path.values():
                    for code, answer in operation.get("responses", {}).items():
                        content = answer.get("content", {})
                        if code != "200" and "text/event-stream" in content:
                            content["application/json"] = content.pop("text/event-stream")
            app.openapi_schema = schema
        return app.openapi_schema

    app.openapi = openapi  # type: ignore[method-assign]
    return app


class EventStreamResponse(Response):
    """The answer of a watch: `wmds.api.watches.stream_events` over one stream."""

    media_type = "text/event-stream"

    def __init__(self, hub: WatchHub, stream: EventQueue, keepalive: float) -> None:
        self.hub = hub
        self.stream = stream
        self.keepalive = keepalive
        self.status_code = 200
        self.background = None
        self.init_headers({"Cache-Control": "no-cache", "X-Accel-Buffering": "no"})

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        await stream_events(
            self.hub,
            self.stream,
            scope,
            receive,  # type: ignore[arg-type]
            send,  # type: ignore[arg-type]
            headers=self.raw_headers,
            keepalive=self.keepalive,
        )
