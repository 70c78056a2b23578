"""JSON <-> value conversion: bytes as {"$bytes": base64} both ways, malformed ones refused."""

from __future__ import annotations

import jsonschema_rs
import pytest
from hypothesis import given
from hypothesis import strategies as st

from wmds.api.values import SCHEMA_COMPONENTS, from_json, to_json
from wmds.core.errors import ValidationError

names = st.text().filter(lambda name: name != "$bytes")  # the reserved name (module doc)
values = st.recursive(
    st.none() | st.booleans() | st.integers(-(2**63), 2**63) | st.text() | st.binary(),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(names, inner, max_size=4),
    max_leaves=20,
)


def test_bytes_travel_as_base64_objects() -> None:
    value = {"image": b"\x00\xffjpeg", "list": [b"", 1, {"deep": b"\x01"}], "s": "text"}
    data = to_json(value)
    assert data == {
        "image": {"$bytes": "AP9qcGVn"},
        "list": [{"$bytes": ""}, 1, {"deep": {"$bytes": "AQ=="}}],
        "s": "text",
    }
    assert from_json(data) == value


@given(st.dictionaries(names, values, max_size=5))
def test_round_trip(value: dict[str, object]) -> None:
    assert from_json(to_json(value)) == value


@pytest.mark.parametrize(
    ("data", "message"),
    [
        ({"b": {"$bytes": 3}}, 'value.b."$bytes" must be a base64 string, got int'),
        ({"b": {"$bytes": "not base64!"}}, 'value.b."$bytes" is not valid base64'),
        ({"b": {"$bytes": "AAA"}}, "is not valid base64"),  # padding missing
        ({"b": {"$bytes": "AA==", "x": 1}}, "with other fields ('x')"),
        ({"l": [{"$bytes": None}]}, 'value.l[0]."$bytes" must be a base64 string'),
        ({"b": {"$bytes": "é"}}, "is not valid base64"),
    ],
)
def test_malformed_bytes_are_refused(data: dict[str, object], message: str) -> None:
    with pytest.raises(
        ValidationError,
    ) as caught:
        from_json(data)
    assert message in str(caught.value)
    # ... and the schema /openapi.json declares says so too (a client can know before sending)
    assert not _value_schema().is_valid(data)


def _value_schema() -> jsonschema_rs.Draft202012Validator:
    schema = {"$ref": "#/components/schemas/Value", "components": {"schemas": SCHEMA_COMPONENTS}}
    return jsonschema_rs.Draft202012Validator(schema)


@given(st.dictionaries(names, values, max_size=5))
def test_every_value_as_json_conforms_to_the_schema(value: dict[str, object]) -> None:
    assert _value_schema().is_valid(to_json(value))


def test_the_schema_reserves_the_bytes_field_at_every_depth() -> None:
    # what schemathesis once sent: a nested object with $bytes among other fields
    assert not _value_schema().is_valid({"a": [1, {"x": None, "$bytes": -4, "y": "z"}]})
    assert not _value_schema().is_valid({"$bytes": "AA=="})  # a value itself is never bytes
    assert _value_schema().is_valid({"a": [1, {"$bytes": "AA=="}], "b": {"c": None}})
