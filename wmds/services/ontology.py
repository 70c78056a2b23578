"""The team ontology: every topic, key pattern and value schema of the Common World Model.

This module is the one place that names them (docs/ontology.md explains each and why a topic
is winner-only or keeps siblings). Each value kind is a pydantic model (strict, ``extra`` fields
forbidden, frozen); `SCHEMAS` maps (topic, key pattern) to its model. `check` validates a value
before it is written and raises `OntologyError` naming topic, key and field; `parse` returns the
typed model; `to_value` turns a model back into the JSON object stored. The ``*_key`` functions
build keys, so no service spells a key by hand.
"""

from __future__ import annotations

import math
import re
import secrets
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Annotated, Any, Literal, TypeVar

from pydantic import BaseModel, ConfigDict, Field, model_validator
from pydantic import ValidationError as PydanticValidationError

from wmds.core.ids import KEY_MAX, NODE_ID_MAX, check_key

# -- limits ------------------------------------------------------------------------------------

TEXT_MAX = 200  # names, labels, reasons, titles
NOTES_MAX = 4000  # free text of objects and annotations
ID_MAX = 64  # ids of POIs, objects, snapshots, annotations, commands
COORD_MAX = 1e6  # metres: any coordinate of a world frame
CELLS_MAX = 1_000_000  # cells along one side of a map
TILE_SIZE_MAX = 1024  # cells along one side of a tile
SPEED_MAX = 10.0  # m/s, and rad/s for turning
JPEG_MAX = 3 * 1024 * 1024  # bytes of a snapshot image (the node's value limit is 4 MiB)
THUMB_MAX = 64 * 1024  # bytes of a thumbnail
TILE_DATA_MAX = 2 * 1024 * 1024  # bytes of one compressed tile
IMAGE_SIDE_MAX = 20_000  # pixels

SEGMENT = r"[A-Za-z0-9._:@+=~-]+"  # one key segment (wmds.core.ids)
_JPEG_MAGIC = b"\xff\xd8\xff"


# The typed writer fields (issue 13): DEPRECATED, optional and ignored. Who wrote a version is
# its writer, the member of its dot's origin (verified by its signature in a team with an
# authority), never a field the writer typed. This version's services still write them, for
# nodes of the previous version, which require them; the next stops writing them and the one
# after removes them (docs/ontology.md, "Writers are derived, not typed").
WRITER_FIELDS: dict[str, tuple[str, ...]] = {
    "Alert": ("set_by",),
    "OperationState": ("changed_by",),
    "CommandHolder": ("holder_name",),
    "Poi": ("designated_by",),
    "RobotCommand": ("issued_by",),
    "Velocity": ("issued_by",),
    "ObjectOfInterest": ("created_by", "edited_by"),
}


class OntologyError(ValueError):
    """A key or value does not follow the team ontology; the message names topic, key, field."""


# -- field types -------------------------------------------------------------------------------

Text = Annotated[str, Field(max_length=TEXT_MAX)]
Notes = Annotated[str, Field(max_length=NOTES_MAX)]
NodeId = Annotated[
    str, Field(min_length=1, max_length=NODE_ID_MAX, pattern=r"^[A-Za-z0-9][A-Za-z0-9._-]*$")
]
NodeRef = Annotated[str, Field(max_length=NODE_ID_MAX, pattern=r"^([A-Za-z0-9][A-Za-z0-9._-]*)?$")]
Id = Annotated[str, Field(min_length=1, max_length=ID_MAX, pattern=f"^{SEGMENT}$")]
IdRef = Annotated[str, Field(max_length=ID_MAX, pattern=f"^({SEGMENT})?$")]  # an id or ""
Coord = Annotated[float, Field(allow_inf_nan=False, ge=-COORD_MAX, le=COORD_MAX)]
Heading = Annotated[float, Field(allow_inf_nan=False, ge=-math.tau, le=math.tau)]
Fraction = Annotated[float, Field(allow_inf_nan=False, ge=0.0, le=1.0)]
Speed = Annotated[float, Field(allow_inf_nan=False, ge=-SPEED_MAX, le=SPEED_MAX)]
Millis = Annotated[int, Field(ge=0, lt=2**63)]
Cell = Annotated[int, Field(ge=-CELLS_MAX, le=CELLS_MAX)]
TileIndex = Annotated[int, Field(ge=-CELLS_MAX, le=CELLS_MAX)]
JausId = Annotated[str, Field(max_length=17, pattern=r"^\d{1,5}\.\d{1,3}\.\d{1,3}$")]

Role = Literal["commander", "operator", "analyst", "robot", "sim", "gateway", "tak"]
RobotKind = Literal["", "mapper", "surveyor"]
LocationSource = Literal["self-located", "estimate", "manual"]
PoiStatus = Literal["open", "assigned", "visited", "removed"]
CommandKind = Literal["goto_poi", "snapshot", "initial_pose", "explore", "stop"]
AckState = Literal["accepted", "refused", "in_progress", "done", "failed"]
RobotMode = Literal["idle", "teleop", "navigating", "exploring", "stopped"]
Codec = Literal["zstdq5", "zstd1d", "zstd1", "zlib6"]
AnnotationKind = Literal["cell", "region"]
AnnotationLabel = Literal["hazard", "blocked", "text"]


class Schema(BaseModel):
    """Base of every value schema: strict types, no unknown fields, immutable."""

    # Built on first use (defer_build): a console imports every schema, and shows a few first.
    model_config = ConfigDict(extra="forbid", strict=True, frozen=True, defer_build=True)


# -- team, positions, alerts -------------------------------------------------------------------


class NodeInfo(Schema):
    """`team` /nodes/<node>/info: who a node is."""

    name: Text
    role: Role
    robot_kind: RobotKind = ""
    jaus_id: JausId  # "subsystem.node.component"

    @model_validator(mode="after")
    def _check(self) -> NodeInfo:
        subsystem, node, component = (int(part) for part in self.jaus_id.split("."))
        if subsystem > 65535 or node > 255 or component > 255:
            raise ValueError(
                f"field 'jaus_id': {self.jaus_id!r} is out of range"
                " (subsystem 0..65535, node 0..255, component 0..255)"
            )
        if self.robot_kind and self.role not in ("robot", "sim"):
            raise ValueError(f"field 'robot_kind': only a robot has one, not a {self.role}")
        return self


class Location(Schema):
    """`positions` /nodes/<node>/location: where a node is (winner-only)."""

    x: Coord
    y: Coord
    heading: Heading  # radians, counter-clockwise from +x
    frame: Literal["map"] = "map"
    source: LocationSource
    stamp_ms: Millis  # the writer's wall clock: for display only, never for ordering


class Alert(Schema):
    """`alerts` /nodes/<node>/alert: a node's alert (siblings kept)."""

    active: bool
    reason: Text = ""
    set_by: NodeRef = ""  # DEPRECATED (see WRITER_FIELDS)


# -- operation ---------------------------------------------------------------------------------


class OperationState(Schema):
    """`operation` /state: whether the operation runs."""

    running: bool
    changed_by: NodeRef = ""  # DEPRECATED (see WRITER_FIELDS)


class CommandHolder(Schema):
    """`operation` /command: who holds command ("" when nobody does)."""

    holder: NodeRef  # "" when released; who holds command is this version's writer
    holder_name: Text = ""  # DEPRECATED (see WRITER_FIELDS)


class GeoOrigin(Schema):
    """`operation` /origin: where the map frame's origin is on the earth (WGS 84), so that
    every member converts map coordinates the same way (`wm_cot.geo`)."""

    lat: Annotated[float, Field(allow_inf_nan=False, ge=-89.0, le=89.0)]  # degrees
    lon: Annotated[float, Field(allow_inf_nan=False, ge=-180.0, le=180.0)]  # degrees
    heading: Annotated[float, Field(allow_inf_nan=False, ge=0.0, lt=360.0)] = 0.0  # of +y


# -- pois --------------------------------------------------------------------------------------


class Poi(Schema):
    """`pois` /pois/<id>: a point of interest."""

    x: Coord
    y: Coord
    label: Text
    designated_by: NodeRef = ""  # DEPRECATED (see WRITER_FIELDS)
    status: PoiStatus = "open"


class PoiProposal(Schema):
    """`pois` /proposals/<id>: a point someone outside the team marked (a TAK marker, brought in
    by a gateway), for the commander to accept as a POI or dismiss."""

    x: Coord
    y: Coord
    label: Text
    source: Literal["tak"] = "tak"
    callsign: Text = ""  # who marked it, as the source names them
    uid: Annotated[str, Field(max_length=128)] = ""  # the source's own id of the marker


# -- commands ----------------------------------------------------------------------------------


class RobotCommand(Schema):
    """`commands` /robots/<robot>/command: the latest command to a robot."""

    id: Id
    kind: CommandKind
    poi: Id | None = None
    x: Coord | None = None
    y: Coord | None = None
    heading: Heading | None = None
    issued_by: NodeRef = ""  # DEPRECATED (see WRITER_FIELDS)

    @model_validator(mode="after")
    def _check(self) -> RobotCommand:
        if self.kind == "goto_poi" and self.poi is None:
            raise ValueError("field 'poi': a goto_poi command needs the POI id")
        if self.kind == "initial_pose":
            for name in ("x", "y", "heading"):
                if getattr(self, name) is None:
                    raise ValueError(f"field '{name}': an initial_pose command needs x, y, heading")
        if (self.x is None) != (self.y is None):
            raise ValueError("field 'y': x and y go together")
        return self


class CommandAck(Schema):
    """`commands` /robots/<robot>/ack: the robot's answer to its latest command."""

    command_id: Id
    state: AckState
    reason: Text = ""
    progress: Fraction = 0.0


class Goal(Schema):
    """Where a robot is heading (part of `RobotStatus`)."""

    x: Coord
    y: Coord
    poi: IdRef = ""


class RobotStatus(Schema):
    """`commands` /robots/<robot>/status: what a robot is doing."""

    mode: RobotMode
    goal: Goal | None = None
    path_progress: Fraction = 0.0
    message: Text = ""


# -- teleop ------------------------------------------------------------------------------------


class Velocity(Schema):
    """`teleop` /robots/<robot>/velocity: the teleoperation velocity (winner-only)."""

    linear: Speed  # m/s
    angular: Speed  # rad/s
    issued_by: NodeRef = ""  # DEPRECATED (see WRITER_FIELDS)
    seq: Annotated[int, Field(ge=0, lt=2**63)]


# -- map ---------------------------------------------------------------------------------------


class MapMeta(Schema):
    """`map` /meta: the occupancy grid's geometry."""

    resolution: Annotated[float, Field(allow_inf_nan=False, gt=0.0, le=100.0)]  # m per cell
    width: Annotated[int, Field(ge=0, le=CELLS_MAX)]  # cells
    height: Annotated[int, Field(ge=0, le=CELLS_MAX)]  # cells
    origin_x: Coord  # world coordinates (m) of cell (0, 0)
    origin_y: Coord
    tile_size: Annotated[int, Field(ge=1, le=TILE_SIZE_MAX)]  # cells along a tile's side
    frame: Literal["map"] = "map"


class MapTile(Schema):
    """`map` /tiles/<tx>/<ty>: one compressed tile of the grid (winner-only)."""

    tx: TileIndex
    ty: TileIndex
    codec: Codec
    rows: Annotated[int, Field(ge=1, le=TILE_SIZE_MAX)]
    cols: Annotated[int, Field(ge=1, le=TILE_SIZE_MAX)]
    data: Annotated[bytes, Field(max_length=TILE_DATA_MAX)]


class Annotation(Schema):
    """`annotations` /annotations/<id>: a label on a cell or a region of cells (siblings kept)."""

    kind: AnnotationKind
    x0: Cell  # cells, inclusive
    y0: Cell
    x1: Cell
    y1: Cell
    label: AnnotationLabel
    text: Notes = ""
    author: NodeId

    @model_validator(mode="after")
    def _check(self) -> Annotation:
        if self.x1 < self.x0 or self.y1 < self.y0:
            raise ValueError("field 'x1': a region needs x0 <= x1 and y0 <= y1")
        if self.kind == "cell" and (self.x0 != self.x1 or self.y0 != self.y1):
            raise ValueError("field 'kind': a cell annotation has x0 == x1 and y0 == y1")
        return self


# -- snapshots, objects ------------------------------------------------------------------------


class SnapshotValue(Schema):
    """`snapshots` /snapshots/<id>: a JPEG image with its thumbnail and the pose it was taken at."""

    robot: NodeId
    jpeg: Annotated[bytes, Field(min_length=4, max_length=JPEG_MAX)]
    thumb: Annotated[bytes, Field(min_length=4, max_length=THUMB_MAX)]
    width: Annotated[int, Field(ge=1, le=IMAGE_SIDE_MAX)]
    height: Annotated[int, Field(ge=1, le=IMAGE_SIDE_MAX)]
    x: Coord
    y: Coord
    heading: Heading
    poi: IdRef = ""
    taken_ms: Millis

    @model_validator(mode="after")
    def _check(self) -> SnapshotValue:
        for name in ("jpeg", "thumb"):
            if not getattr(self, name).startswith(_JPEG_MAGIC):
                raise ValueError(f"field '{name}': not a JPEG image")
        return self


class ObjectOfInterest(Schema):
    """`objects` /objects/<id>: an object of interest (siblings kept)."""

    title: Annotated[str, Field(min_length=1, max_length=TEXT_MAX)]
    notes: Notes = ""
    hazard: bool = False
    snapshot: IdRef = ""
    x: Coord | None = None
    y: Coord | None = None
    created_by: NodeRef = ""  # DEPRECATED (see WRITER_FIELDS)
    edited_by: NodeRef = ""  # DEPRECATED (see WRITER_FIELDS)
    edited_ms: Millis  # the editor's wall clock: for display only

    @model_validator(mode="after")
    def _check(self) -> ObjectOfInterest:
        if (self.x is None) != (self.y is None):
            raise ValueError("field 'y': x and y go together")
        return self


S = TypeVar("S", bound=Schema)

# -- topics, keys, registry --------------------------------------------------------------------

TEAM = "team"
POSITIONS = "positions"
ALERTS = "alerts"
OPERATION = "operation"
POIS = "pois"
COMMANDS = "commands"
TELEOP = "teleop"
MAP = "map"
ANNOTATIONS = "annotations"
SNAPSHOTS = "snapshots"
OBJECTS = "objects"

TOPICS = frozenset(
    {
        TEAM,
        POSITIONS,
        ALERTS,
        OPERATION,
        POIS,
        COMMANDS,
        TELEOP,
        MAP,
        ANNOTATIONS,
        SNAPSHOTS,
        OBJECTS,
    }
)
# Only the latest version matters here; every node must configure the same set (docs/ontology.md).
WINNER_ONLY = frozenset({POSITIONS, MAP, TELEOP})

SCHEMAS: dict[tuple[str, str], type[Schema]] = {
    (TEAM, "/nodes/<node>/info"): NodeInfo,
    (POSITIONS, "/nodes/<node>/location"): Location,
    (ALERTS, "/nodes/<node>/alert"): Alert,
    (OPERATION, "/state"): OperationState,
    (OPERATION, "/command"): CommandHolder,
    (OPERATION, "/origin"): GeoOrigin,
    (POIS, "/pois/<id>"): Poi,
    (POIS, "/proposals/<id>"): PoiProposal,
    (COMMANDS, "/robots/<robot>/command"): RobotCommand,
    (COMMANDS, "/robots/<robot>/ack"): CommandAck,
    (COMMANDS, "/robots/<robot>/status"): RobotStatus,
    (TELEOP, "/robots/<robot>/velocity"): Velocity,
    (MAP, "/meta"): MapMeta,
    (MAP, "/tiles/<tx>/<ty>"): MapTile,
    (ANNOTATIONS, "/annotations/<id>"): Annotation,
    (SNAPSHOTS, "/snapshots/<id>"): SnapshotValue,
    (OBJECTS, "/objects/<id>"): ObjectOfInterest,
}

_PARAM = re.compile(r"<([a-z]+)>")
_PARAM_RE = {
    "node": r"[A-Za-z0-9][A-Za-z0-9._-]{0,31}",
    "robot": r"[A-Za-z0-9][A-Za-z0-9._-]{0,31}",
    "id": f"{SEGMENT}",
    "tx": r"-?[0-9]{1,7}",
    "ty": r"-?[0-9]{1,7}",
}


@dataclass(frozen=True, slots=True)
class KeyMatch:
    """A key resolved against the ontology: its pattern, schema and the parameters in it."""

    topic: str
    pattern: str
    model: type[Schema]
    params: Mapping[str, str]


def _compile(pattern: str) -> re.Pattern[str]:
    parts = _PARAM.split(pattern)
    regex = "".join(
        f"(?P<{part}>{_PARAM_RE[part]})" if index % 2 else re.escape(part)
        for index, part in enumerate(parts)
    )
    return re.compile(regex)


_COMPILED: dict[str, list[tuple[re.Pattern[str], str, type[Schema]]]] = {}
for (_topic, _pattern), _model in SCHEMAS.items():
    _COMPILED.setdefault(_topic, []).append((_compile(_pattern), _pattern, _model))


def match(topic: str, key: str) -> KeyMatch:
    """The schema `key` of `topic` must follow; `OntologyError` if the ontology has none."""
    patterns = _COMPILED.get(topic)
    if patterns is None:
        raise OntologyError(
            f"topic {topic!r} is not in the team ontology (known: {sorted(TOPICS)})"
        )
    if isinstance(key, str) and len(key) <= KEY_MAX:
        for regex, pattern, model in patterns:
            found = regex.fullmatch(key)
            if found is not None:
                return KeyMatch(topic, pattern, model, found.groupdict())
    known = ", ".join(pattern for _, pattern, _ in patterns)
    raise OntologyError(f"{topic} {key}: key does not match any key pattern of {topic} ({known})")


def parse(topic: str, key: str, value: object) -> Schema:
    """The typed model of `value` at `key` of `topic`; `OntologyError` naming the field if bad."""
    found = match(topic, key)
    if isinstance(value, BaseModel):
        value = to_value(value)
    if not isinstance(value, dict):
        raise OntologyError(
            f"{topic} {key}: value must be a JSON object (dict), got {type(value).__name__}"
        )
    try:
        model = found.model.model_validate(value)
    except PydanticValidationError as exc:
        raise OntologyError(f"{topic} {key}: {_describe(exc)}") from None
    if isinstance(model, MapTile) and (str(model.tx), str(model.ty)) != (
        found.params["tx"],
        found.params["ty"],
    ):
        raise OntologyError(f"{topic} {key}: field 'tx': tx and ty must be the ones in the key")
    return model


def build(model: type[S], topic: str, key: str, **fields: Any) -> S:
    """A `model` value for `key` of `topic` from `fields` (None ones left out), validated like
    `parse`: `OntologyError` naming the field if one is bad."""
    value = parse(topic, key, {name: v for name, v in fields.items() if v is not None})
    if not isinstance(value, model):
        raise OntologyError(
            f"{topic} {key}: holds a {type(value).__name__}, not a {model.__name__}"
        )
    return value


def check(topic: str, key: str, value: object) -> None:
    """Raise `OntologyError` unless `value` is a valid value for `key` of `topic`."""
    parse(topic, key, value)


def to_value(model: BaseModel) -> dict[str, Any]:
    """The JSON object stored for `model` (optional fields left unset are omitted)."""
    return model.model_dump(mode="python", exclude_none=True)


def _describe(exc: PydanticValidationError) -> str:
    messages = []
    for error in exc.errors(include_url=False):
        message = str(error["msg"]).removeprefix("Value error, ")
        location = ".".join(str(part) for part in error["loc"])
        messages.append(f"field '{location}': {message}" if location else message)
    return "; ".join(messages)


# -- key builders ------------------------------------------------------------------------------

STATE_KEY = "/state"
COMMAND_KEY = "/command"
ORIGIN_KEY = "/origin"
PROPOSALS_PREFIX = "/proposals"
TAK_PREFIX = "tak-"  # the node ids of TAK users a gateway brings in (wmds.services.rules)
META_KEY = "/meta"
NODES_PREFIX = "/nodes"
POIS_PREFIX = "/pois"
ROBOTS_PREFIX = "/robots"
TILES_PREFIX = "/tiles"
ANNOTATIONS_PREFIX = "/annotations"
SNAPSHOTS_PREFIX = "/snapshots"
OBJECTS_PREFIX = "/objects"


def _key(key: str) -> str:
    try:
        return check_key(key)
    except ValueError as exc:
        raise OntologyError(str(exc)) from None


def _segment(value: str, what: str) -> str:
    if not isinstance(value, str) or not re.fullmatch(SEGMENT, value) or len(value) > ID_MAX:
        raise OntologyError(f"{what} {value!r} is not a valid id (1 to {ID_MAX} of {SEGMENT})")
    return value


def info_key(node: str) -> str:
    return _key(f"/nodes/{_segment(node, 'node')}/info")


def location_key(node: str) -> str:
    return _key(f"/nodes/{_segment(node, 'node')}/location")


def alert_key(node: str) -> str:
    return _key(f"/nodes/{_segment(node, 'node')}/alert")


def poi_key(poi_id: str) -> str:
    return _key(f"/pois/{_segment(poi_id, 'POI')}")


def proposal_key(proposal_id: str) -> str:
    return _key(f"/proposals/{_segment(proposal_id, 'proposal')}")


def command_key(robot: str) -> str:
    return _key(f"/robots/{_segment(robot, 'robot')}/command")


def ack_key(robot: str) -> str:
    return _key(f"/robots/{_segment(robot, 'robot')}/ack")


def status_key(robot: str) -> str:
    return _key(f"/robots/{_segment(robot, 'robot')}/status")


def velocity_key(robot: str) -> str:
    return _key(f"/robots/{_segment(robot, 'robot')}/velocity")


def tile_key(tx: int, ty: int) -> str:
    return _key(f"/tiles/{int(tx)}/{int(ty)}")


def annotation_key(annotation_id: str) -> str:
    return _key(f"/annotations/{_segment(annotation_id, 'annotation')}")


def snapshot_key(snapshot_id: str) -> str:
    return _key(f"/snapshots/{_segment(snapshot_id, 'snapshot')}")


def object_key(object_id: str) -> str:
    return _key(f"/objects/{_segment(object_id, 'object')}")


def key_param(topic: str, key: str, name: str) -> str:
    """A parameter of a key, e.g. ``key_param("pois", "/pois/p1", "id") == "p1"``."""
    return match(topic, key).params[name]


def new_id(prefix: str) -> str:
    """A fresh id such as 'poi-3f9a1c2b7e' (random: ids are made on any node, unsynchronised)."""
    return _segment(f"{prefix}-{secrets.token_hex(5)}", "id")
