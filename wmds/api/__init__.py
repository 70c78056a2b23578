"""The REST interface of a node: the FastAPI app (`create_app`), served inside the node's event
loop by `RestServer`; `values` converts between JSON and WMDS values (bytes as
``{"$bytes": base64}``). The routes and their contract are described in `wmds.api.app` and in
the app's own ``/openapi.json``.
"""

from wmds.api.app import API_PREFIX, create_app
from wmds.api.server import RestError, RestServer
from wmds.api.values import from_json, to_json

__all__ = ["API_PREFIX", "RestError", "RestServer", "create_app", "from_json", "to_json"]
