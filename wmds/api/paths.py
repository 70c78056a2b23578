"""The URL paths and a few constants of the REST API, shared by the server, `RestStore` and
the `wmds` command.

Kept free of FastAPI and httpx (this package's ``__init__`` loads the app lazily), so the
command-line clients start without importing the server.
"""

from __future__ import annotations

from urllib.parse import quote

API_PREFIX = "/api/v1"
KEEPALIVE_S = 15.0  # seconds between two keep-alive comments of an idle watch stream
VALUE_INLINE_MAX = 64 * 1024  # bytes: a watch event whose values encode to more is a notice


def item_path(topic: str, key: str) -> str:
    """The URL path of an item; '.' and '..' segments are encoded, or clients drop them."""
    segments = []
    for segment in key.lstrip("/").split("/"):
        if segment in (".", ".."):
            segments.append(segment.replace(".", "%2E"))
        else:
            segments.append(quote(segment, safe="._-~:@+="))
    return f"{API_PREFIX}/topics/{quote(topic, safe='')}/items/" + "/".join(segments)
