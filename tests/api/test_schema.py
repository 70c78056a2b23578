"""schemathesis against the live REST API: a real node served by uvicorn on 127.0.0.1.

The node and its server run in an event loop of their own thread (the node is not
thread-safe, so it must live where uvicorn calls the app); schemathesis sends its generated
requests (valid and invalid) over HTTP and checks that no answer is a 5xx and that every
answer conforms to `/openapi.json` (status code, content type, body schema, and headers). The
watch stream never ends by itself, so it is left to tests/api/test_app.py.

The `WM-Context` request header is an opaque token that a schema cannot generate: a valid
request (positive mode) that carries one gets a real token of its item (of the empty context,
which any write may carry); invalid requests keep what schemathesis made, which the node must
refuse with a 4xx.

Requests carry the node's token (`AUTH`); the schema declares it (a bearer scheme), so the
requests schemathesis makes with tokens of its own are refused with a 401 the schema lists.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any
from urllib.parse import unquote

import pytest
import schemathesis
from hypothesis import HealthCheck, given, settings
from schemathesis.generation import GenerationMode

from tests.api.conftest import AUTH, ServedNode
from wmds.api.context_token import HEADER, context_token
from wmds.core.vclock import VersionVector

MAX_EXAMPLES = int(os.environ.get("ST_EXAMPLES", "40"))  # more: ST_EXAMPLES=1500
SEEDED = {"x": 1.0, "raw": b"\x00\x01"}


@pytest.fixture(scope="module")
def served_url() -> Iterator[str]:
    with tempfile.TemporaryDirectory() as tmp:
        served = ServedNode(Path(tmp) / "node")
        served.start(lambda node: node.topic("team").put("/nodes/o1/location", SEEDED))
        try:
            yield served.url
        finally:
            served.stop()


@pytest.fixture(scope="module")
def api_schema(served_url: str) -> Any:
    return schemathesis.openapi.from_url(f"{served_url}/openapi.json")


# Every operation but the watch stream. (schemathesis' own pytest integration, `from_fixture`,
# does not work with pytest 9, so the operations are driven here with hypothesis directly.)
OPERATIONS = [
    "GET /api/v1/node",
    "GET /api/v1/topics",
    "GET /api/v1/topics/{topic}/keys",
    "GET /api/v1/topics/{topic}/items/{key}",
    "PUT /api/v1/topics/{topic}/items/{key}",
    "DELETE /api/v1/topics/{topic}/items/{key}",
    "POST /api/v1/subscriptions",
    "DELETE /api/v1/subscriptions/{topic}",
]


def test_the_schema_lists_every_operation(api_schema: Any) -> None:
    labels = {result.ok().label for result in api_schema.get_all_operations()}
    assert labels == {*OPERATIONS, "GET /api/v1/topics/{topic}/watch"}


# Valid and invalid requests for each operation; those without inputs have no invalid ones.
CASES = [
    (label, mode)
    for label in OPERATIONS
    for mode in GenerationMode
    if mode.is_positive or "{" in label or label.startswith("POST")
]


@pytest.mark.parametrize(("label", "mode"), CASES, ids=[f"{lb} {md}" for lb, md in CASES])
def test_operation_conforms_to_the_schema(
    api_schema: Any, served_url: str, label: str, mode: GenerationMode
) -> None:
    operation = api_schema.find_operation_by_label(label)
    assert operation is not None, label

    @given(case=operation.as_strategy(generation_mode=mode))
    @settings(
        max_examples=MAX_EXAMPLES,
        deadline=None,
        database=None,
        suppress_health_check=list(HealthCheck),
    )
    def check(case: Any) -> None:
        if mode.is_positive and case.headers and HEADER in case.headers:
            # (schemathesis may hold the key percent-encoded; a key never holds '%' itself)
            topic, key = case.path_parameters["topic"], unquote(case.path_parameters["key"])
            case.headers[HEADER] = context_token(topic, "/" + key, VersionVector())
        response = case.call_and_validate(base_url=served_url, headers=AUTH)
        assert response.status_code < 500, response.text

    check()


@pytest.mark.parametrize("label", [*OPERATIONS, "GET /api/v1/topics/{topic}/watch"])
def test_without_the_token_every_operation_is_a_401_of_the_schema(
    api_schema: Any, served_url: str, label: str
) -> None:
    operation = api_schema.find_operation_by_label(label)
    assert operation is not None, label

    @given(case=operation.as_strategy(generation_mode=GenerationMode.POSITIVE))
    @settings(max_examples=5, deadline=None, database=None, suppress_health_check=list(HealthCheck))
    def check(case: Any) -> None:
        assert case.headers is not None and case.headers["Authorization"].startswith("Bearer ")
        response = case.call_and_validate(base_url=served_url)  # its own, made-up token
        assert response.status_code == 401, response.text

    check()
