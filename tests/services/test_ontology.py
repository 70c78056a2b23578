"""The team ontology: every schema accepts a good value and refuses a bad one naming the field."""

from __future__ import annotations

import math
from typing import Any

import pytest
from hypothesis import given
from hypothesis import strategies as st

from wmds.core.config import TEAM_WINNER_ONLY, TOPIC_PRIORITIES
from wmds.core.ids import check_key
from wmds.services import ontology as o

JPEG = b"\xff\xd8\xff\xe0" + b"\x00" * 16

GOOD: dict[tuple[str, str], tuple[str, dict[str, Any]]] = {
    (o.TEAM, "/nodes/<node>/info"): (
        "/nodes/mapper-1a2b3c/info",
        {"name": "Mapper", "role": "robot", "robot_kind": "mapper", "jaus_id": "1.2.1"},
    ),
    (o.POSITIONS, "/nodes/<node>/location"): (
        "/nodes/op-1/location",
        {"x": 1.5, "y": -2, "heading": 0.3, "frame": "map", "source": "manual", "stamp_ms": 5},
    ),
    (o.ALERTS, "/nodes/<node>/alert"): (
        "/nodes/op-1/alert",
        {"active": True, "reason": "man down", "set_by": "op-1"},
    ),
    (o.OPERATION, "/state"): ("/state", {"running": True, "changed_by": "cmd-1"}),
    (o.OPERATION, "/command"): ("/command", {"holder": "", "holder_name": ""}),
    (o.OPERATION, "/origin"): ("/origin", {"lat": 48.85, "lon": 2.35, "heading": 30.0}),
    (o.POIS, "/proposals/<id>"): (
        "/proposals/tak-1a2b",
        {"x": 1.0, "y": -2.0, "label": "cache", "source": "tak", "callsign": "VIPER", "uid": "u"},
    ),
    (o.POIS, "/pois/<id>"): (
        "/pois/p1",
        {"x": 3.0, "y": 4.0, "label": "door", "designated_by": "cmd-1", "status": "open"},
    ),
    (o.COMMANDS, "/robots/<robot>/command"): (
        "/robots/surveyor-1/command",
        {"id": "c1", "kind": "goto_poi", "poi": "p1", "issued_by": "op-2"},
    ),
    (o.COMMANDS, "/robots/<robot>/ack"): (
        "/robots/surveyor-1/ack",
        {"command_id": "c1", "state": "in_progress", "reason": "", "progress": 0.5},
    ),
    (o.COMMANDS, "/robots/<robot>/status"): (
        "/robots/surveyor-1/status",
        {
            "mode": "navigating",
            "goal": {"x": 3.0, "y": 4.0, "poi": "p1"},
            "path_progress": 0.2,
            "message": "on my way",
        },
    ),
    (o.TELEOP, "/robots/<robot>/velocity"): (
        "/robots/surveyor-1/velocity",
        {"linear": 0.5, "angular": -0.2, "issued_by": "op-2", "seq": 7},
    ),
    (o.MAP, "/meta"): (
        "/meta",
        {
            "resolution": 0.05,
            "width": 400,
            "height": 400,
            "origin_x": -10.0,
            "origin_y": -10.0,
            "tile_size": 64,
            "frame": "map",
        },
    ),
    (o.MAP, "/tiles/<tx>/<ty>"): (
        "/tiles/-1/2",
        {"tx": -1, "ty": 2, "codec": "zstd1", "rows": 64, "cols": 64, "data": b"\x28\xb5"},
    ),
    (o.ANNOTATIONS, "/annotations/<id>"): (
        "/annotations/a1",
        {
            "kind": "region",
            "x0": 1,
            "y0": 2,
            "x1": 5,
            "y1": 2,
            "label": "hazard",
            "text": "",
            "author": "an-1",
        },
    ),
    (o.SNAPSHOTS, "/snapshots/<id>"): (
        "/snapshots/s1",
        {
            "robot": "surveyor-1",
            "jpeg": JPEG,
            "thumb": JPEG,
            "width": 640,
            "height": 480,
            "x": 1.0,
            "y": 2.0,
            "heading": 0.0,
            "poi": "p1",
            "taken_ms": 1,
        },
    ),
    (o.OBJECTS, "/objects/<id>"): (
        "/objects/o1",
        {
            "title": "barrel",
            "notes": "",
            "hazard": False,
            "snapshot": "s1",
            "x": 1.0,
            "y": 2.0,
            "created_by": "cmd-1",
            "edited_by": "an-1",
            "edited_ms": 9,
        },
    ),
}

# One wrong field per schema: (field, wrong value, a piece of pydantic's or our message).
BAD: dict[tuple[str, str], tuple[str, Any, str]] = {
    (o.TEAM, "/nodes/<node>/info"): ("role", "pilot", "Input should be"),
    (o.POSITIONS, "/nodes/<node>/location"): ("x", "1.5", "Input should be a valid number"),
    (o.ALERTS, "/nodes/<node>/alert"): ("active", "yes", "valid boolean"),
    (o.OPERATION, "/state"): ("running", "yes", "valid boolean"),
    (o.OPERATION, "/command"): ("holder", "not an id!", "should match pattern"),
    (o.OPERATION, "/origin"): ("lat", 90.0, "less than or equal to 89"),
    (o.POIS, "/proposals/<id>"): ("source", "radio", "Input should be 'tak'"),
    (o.POIS, "/pois/<id>"): ("x", math.inf, "finite number"),
    (o.COMMANDS, "/robots/<robot>/command"): ("kind", "dance", "Input should be"),
    (o.COMMANDS, "/robots/<robot>/ack"): ("progress", 1.5, "less than or equal to 1"),
    (o.COMMANDS, "/robots/<robot>/status"): ("mode", "flying", "Input should be"),
    (o.TELEOP, "/robots/<robot>/velocity"): ("linear", 99.0, "less than or equal to 10"),
    (o.MAP, "/meta"): ("resolution", 0.0, "greater than 0"),
    (o.MAP, "/tiles/<tx>/<ty>"): ("codec", "gzip", "Input should be"),
    (o.ANNOTATIONS, "/annotations/<id>"): ("label", "scary", "Input should be"),
    (o.SNAPSHOTS, "/snapshots/<id>"): ("jpeg", "not bytes", "valid bytes"),
    (o.OBJECTS, "/objects/<id>"): ("notes", "x" * (o.NOTES_MAX + 1), "at most 4000"),
}


def test_every_schema_has_a_good_and_a_bad_example() -> None:
    assert set(GOOD) == set(o.SCHEMAS) == set(BAD)


def test_winner_only_is_the_team_default_and_every_topic_has_a_priority() -> None:
    assert o.WINNER_ONLY == TEAM_WINNER_ONLY
    assert o.WINNER_ONLY < o.TOPICS
    assert {topic for topic, _ in o.SCHEMAS} == o.TOPICS
    assert set(TOPIC_PRIORITIES) == o.TOPICS
    assert TOPIC_PRIORITIES[o.ALERTS] == 0


@pytest.mark.parametrize("schema", sorted(GOOD), ids=lambda s: f"{s[0]}{s[1]}")
def test_good_values_are_accepted(schema: tuple[str, str]) -> None:
    topic, pattern = schema
    key, value = GOOD[schema]
    o.check(topic, key, value)
    model = o.parse(topic, key, value)
    assert isinstance(model, o.SCHEMAS[schema])
    assert o.match(topic, key).pattern == pattern
    assert o.parse(topic, key, o.to_value(model)) == model  # round trip


@pytest.mark.parametrize("schema", sorted(BAD), ids=lambda s: f"{s[0]}{s[1]}")
def test_a_wrong_field_is_refused_naming_it(schema: tuple[str, str]) -> None:
    topic, _ = schema
    key, value = GOOD[schema]
    field, wrong, message = BAD[schema]
    with pytest.raises(o.OntologyError) as caught:
        o.check(topic, key, {**value, field: wrong})
    text = str(caught.value)
    assert text.startswith(f"{topic} {key}: field '{field}': "), text
    assert message in text


@pytest.mark.parametrize("schema", sorted(GOOD), ids=lambda s: f"{s[0]}{s[1]}")
def test_unknown_and_missing_fields_are_refused(schema: tuple[str, str]) -> None:
    topic, _ = schema
    key, value = GOOD[schema]
    with pytest.raises(o.OntologyError, match="field 'colour': Extra inputs are not permitted"):
        o.check(topic, key, {**value, "colour": "red"})
    required = [n for n, f in o.SCHEMAS[schema].model_fields.items() if f.is_required()]
    assert required
    missing = dict(value)
    del missing[required[0]]
    with pytest.raises(o.OntologyError, match=f"field '{required[0]}': Field required"):
        o.check(topic, key, missing)


def test_the_typed_writer_fields_are_optional_and_still_accepted() -> None:
    """Deprecated (issue 13): who wrote a version is its writer, never these fields. Values
    without them are accepted; values with them (this version's services, older nodes)
    still are, as a node id or ""."""
    models = {model.__name__: model for model in o.SCHEMAS.values()}
    for name, fields in o.WRITER_FIELDS.items():
        for field in fields:
            assert not models[name].model_fields[field].is_required(), (name, field)
    for schema, (key, value) in GOOD.items():
        model = o.SCHEMAS[schema]
        typed = set(o.WRITER_FIELDS.get(model.__name__, ()))
        bare = {k: v for k, v in value.items() if k not in typed}
        o.check(schema[0], key, bare)
        o.check(schema[0], key, value)
    state = {"running": True, "changed_by": "not an id!"}
    with pytest.raises(o.OntologyError, match="field 'changed_by'"):
        o.check(o.OPERATION, o.STATE_KEY, state)


def test_the_message_of_the_brief() -> None:
    value = {"x": "here", "y": 1.0, "label": "door", "designated_by": "cmd-1"}
    with pytest.raises(o.OntologyError) as caught:
        o.check("pois", "/pois/p1", value)
    assert str(caught.value) == "pois /pois/p1: field 'x': Input should be a valid number"
    assert isinstance(caught.value, ValueError)


def test_unknown_topics_keys_and_non_objects_are_refused() -> None:
    with pytest.raises(o.OntologyError, match="topic 'weather' is not in the team ontology"):
        o.check("weather", "/now", {})
    with pytest.raises(o.OntologyError, match=r"pois /poi/p1: key does not match .*/pois/<id>"):
        o.check("pois", "/poi/p1", GOOD[(o.POIS, "/pois/<id>")][1])
    with pytest.raises(o.OntologyError, match="must be a JSON object"):
        o.check("pois", "/pois/p1", [1, 2])
    with pytest.raises(o.OntologyError, match="key does not match"):
        o.check("map", "/tiles/a/2", {})


@pytest.mark.parametrize(
    ("topic", "key", "changes", "field"),
    [
        ("commands", "/robots/r1/command", {"kind": "goto_poi", "poi": None}, "poi"),
        ("commands", "/robots/r1/command", {"kind": "initial_pose", "x": 1.0, "y": 2.0}, "heading"),
        ("annotations", "/annotations/a1", {"x1": 0}, "x1"),
        ("annotations", "/annotations/a1", {"kind": "cell"}, "kind"),
        ("map", "/tiles/-1/2", {"tx": 5}, "tx"),
        ("snapshots", "/snapshots/s1", {"thumb": b"PNG...."}, "thumb"),
        ("team", "/nodes/mapper-1a2b3c/info", {"jaus_id": "1.256.1"}, "jaus_id"),
        ("team", "/nodes/mapper-1a2b3c/info", {"role": "analyst"}, "robot_kind"),
        ("objects", "/objects/o1", {"y": None}, "y"),
        ("positions", "/nodes/op-1/location", {"frame": "odom"}, "frame"),
        ("positions", "/nodes/op-1/location", {"heading": 7.0}, "heading"),
        ("alerts", "/nodes/op-1/alert", {"reason": "r" * (o.TEXT_MAX + 1)}, "reason"),
    ],
)
def test_cross_field_rules_name_the_field(
    topic: str, key: str, changes: dict[str, Any], field: str
) -> None:
    schema = o.match(topic, key)
    value = {**GOOD[(topic, schema.pattern)][1], **changes}
    value = {k: v for k, v in value.items() if v is not None}
    with pytest.raises(o.OntologyError, match=f"^{topic} {key}: field '{field}'"):
        o.check(topic, key, value)


def test_key_builders_make_keys_of_their_patterns() -> None:
    built = {
        o.info_key("n1"): (o.TEAM, "node", "n1"),
        o.location_key("n1"): (o.POSITIONS, "node", "n1"),
        o.alert_key("n1"): (o.ALERTS, "node", "n1"),
        o.poi_key("p1"): (o.POIS, "id", "p1"),
        o.command_key("r1"): (o.COMMANDS, "robot", "r1"),
        o.ack_key("r1"): (o.COMMANDS, "robot", "r1"),
        o.status_key("r1"): (o.COMMANDS, "robot", "r1"),
        o.velocity_key("r1"): (o.TELEOP, "robot", "r1"),
        o.tile_key(-3, 4): (o.MAP, "tx", "-3"),
        o.annotation_key("a1"): (o.ANNOTATIONS, "id", "a1"),
        o.snapshot_key("s1"): (o.SNAPSHOTS, "id", "s1"),
        o.object_key("o1"): (o.OBJECTS, "id", "o1"),
    }
    for key, (topic, param, expected) in built.items():
        assert o.key_param(topic, key, param) == expected
    assert o.key_param(o.MAP, o.tile_key(-3, 4), "ty") == "4"
    with pytest.raises(o.OntologyError, match="not a valid id"):
        o.poi_key("a/b")
    with pytest.raises(o.OntologyError):
        o.object_key("")


def test_new_ids_are_valid_and_distinct() -> None:
    ids = {o.new_id("poi") for _ in range(200)}
    assert len(ids) == 200
    for poi_id in ids:
        assert poi_id.startswith("poi-")
        check_key(o.poi_key(poi_id))


finite = st.floats(min_value=-o.COORD_MAX, max_value=o.COORD_MAX, allow_nan=False)


@given(x=finite, y=finite, label=st.text(max_size=o.TEXT_MAX))
def test_any_finite_poi_round_trips(x: float, y: float, label: str) -> None:
    value = {"x": x, "y": y, "label": label, "designated_by": "n1", "status": "visited"}
    poi = o.parse(o.POIS, "/pois/p", value)
    assert isinstance(poi, o.Poi)
    assert (poi.x, poi.y, poi.label) == (x, y, label)
    assert o.to_value(poi) == value


json_leaf = st.none() | st.booleans() | st.integers() | st.floats() | st.text() | st.binary()
junk = st.dictionaries(
    st.sampled_from(["x", "y", "label", "designated_by", "status", "z"]), json_leaf, max_size=6
)


@given(value=junk)
def test_any_value_is_accepted_or_refused_with_an_ontology_error(value: dict[str, Any]) -> None:
    try:
        poi = o.parse(o.POIS, "/pois/p", value)
    except o.OntologyError as exc:
        assert str(exc).startswith("pois /pois/p: ")
    else:
        assert isinstance(poi, o.Poi) and math.isfinite(poi.x) and math.isfinite(poi.y)
