"""The REST interface of a node: the FastAPI app (`create_app`), served inside the node's event
loop by `RestServer`; `values` converts between JSON and WMDS values (bytes as
``{"$bytes": base64}``). The routes and their contract are described in `wmds.api.app` and in
the app's own ``/openapi.json``.
"""

from __future__ import annotations

from importlib import import_module
from typing import TYPE_CHECKING, Any

from wmds.api.paths import API_PREFIX

if TYPE_CHECKING:
    from wmds.api.app import create_app
    from wmds.api.server import RestError, RestServer
    from wmds.api.values import from_json, to_json

# Loaded on first use: `wmds.api.paths` must not pull FastAPI into a command-line client.
_LAZY = {
    "create_app": "wmds.api.app",
    "RestError": "wmds.api.server",
    "RestServer": "wmds.api.server",
    "from_json": "wmds.api.values",
    "to_json": "wmds.api.values",
}


def __getattr__(name: str) -> Any:
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'wmds.api' has no attribute {name!r}")
    return getattr(import_module(module), name)


__all__ = ["API_PREFIX", "RestError", "RestServer", "create_app", "from_json", "to_json"]
