"""The REST form of a read's causal context: an opaque, URL-safe token bound to one item.

A client reads an item (`GET`: header ``WM-Context``, body field ``context``) and hands the
token back with its write (`PUT` or `DELETE`, header ``WM-Context``): the write then supersedes
exactly the versions that read returned (`wmds.core.store.TopicStore.put`). The token names
the topic and key it was read from, so a context read from one item can never supersede the
versions of another: `parse_context_token` refuses it.

Format (version 1; clients must treat it as opaque): base64url without padding of the msgpack
array ``[1, tag, counters, dots]``, where ``tag`` is 4 bytes of BLAKE2b over ``topic NUL key``,
``counters`` a map origin -> counter and ``dots`` a list of ``[origin, counter]`` beyond them.
Kept free of FastAPI and httpx: the server, `RestStore` and the `wmds` command share it.
"""

from __future__ import annotations

import base64
import binascii
import hashlib

import msgpack

from wmds.core.codec import CONTEXT_DOTS_MAX, CONTEXT_MAX, MAX_COUNTER, packb
from wmds.core.dot import Dot
from wmds.core.errors import ValidationError
from wmds.core.ids import check_origin
from wmds.core.vclock import VersionVector

HEADER = "WM-Context"
TOKEN_VERSION = 1
TOKEN_MAX = 8192  # characters: far above a team's context, below HTTP header limits


class ContextTokenError(ValueError):
    """A ``WM-Context`` token that is malformed or belongs to another item (one line)."""


def _tag(topic: str, key: str) -> bytes:
    return hashlib.blake2b(f"{topic}\0{key}".encode(), digest_size=4).digest()


def context_token(topic: str, key: str, context: VersionVector) -> str:
    """The token of `context`, read from `key` of `topic`."""
    dots = [[dot.node, dot.counter] for dot in sorted(context.dots)]
    raw = packb([TOKEN_VERSION, _tag(topic, key), context.counters(), dots])
    return base64.urlsafe_b64encode(raw).rstrip(b"=").decode("ascii")


def parse_context_token(topic: str, key: str, token: str) -> VersionVector:
    """The context a token carries; `ContextTokenError` if it is not one of ours for this
    item (the message says which, in one line)."""
    token = token.strip()
    if not token:
        raise ContextTokenError(f"the {HEADER} header is empty (send the token a read returned)")
    if len(token) > TOKEN_MAX:
        raise ContextTokenError(f"the {HEADER} token is longer than {TOKEN_MAX} characters")
    try:
        raw = base64.urlsafe_b64decode(token + "=" * (-len(token) % 4))
        item = msgpack.unpackb(raw, raw=False, strict_map_key=True, use_list=True)
    except (binascii.Error, ValueError, msgpack.UnpackException):
        raise ContextTokenError(
            f"the {HEADER} header is not a context token (send the token a read returned,"
            " unchanged)"
        ) from None
    if not (isinstance(item, list) and len(item) == 4 and item[0] == TOKEN_VERSION):
        raise ContextTokenError(f"the {HEADER} token is not a version {TOKEN_VERSION} context")
    _, tag, counters, dots = item
    if tag != _tag(topic, key):
        raise ContextTokenError(
            f"the {HEADER} token was read from another item, not {key} of topic {topic!r}"
        )
    try:
        return _vector(counters, dots)
    except (ValidationError, TypeError, ValueError) as exc:
        raise ContextTokenError(f"the {HEADER} token is damaged: {exc}") from None


def _vector(counters: object, dots: object) -> VersionVector:
    if not isinstance(counters, dict) or len(counters) > CONTEXT_MAX:
        raise ValueError(f"its counters are not a map of at most {CONTEXT_MAX} origins")
    if not isinstance(dots, list) or len(dots) > CONTEXT_DOTS_MAX:
        raise ValueError(f"its dots are not a list of at most {CONTEXT_DOTS_MAX}")
    entries = {check_origin(node): _counter(counter) for node, counter in counters.items()}
    beyond = []
    for dot in dots:
        if not isinstance(dot, list) or len(dot) != 2:
            raise ValueError("a dot is not [origin, counter]")
        beyond.append(Dot(check_origin(dot[0]), _counter(dot[1])))
    return VersionVector(entries, beyond)


def _counter(value: object) -> int:
    if type(value) is not int or not 0 < value <= MAX_COUNTER:
        raise ValueError(f"counter {value!r} is not in 1..{MAX_COUNTER}")
    return value
