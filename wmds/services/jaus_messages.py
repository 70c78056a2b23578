"""JAUS conventions and the World Model PUBSUB message set, sans-IO: ids, codes, wire format.

This module owns what a JAUS-style message *is*, and nothing about where it goes:

- `JausId`: a component address ``subsystem.node.component`` (1-65534, 1-254, 1-254), parsed
  from and formatted as text, packed as 4 bytes; `BROADCAST` (65535.255.255) is accepted only
  as a destination.
- The message codes (16-bit): the standard JAUS classes are kept (commands 0x0000-0x1FFF,
  queries 0x2000-0x3FFF, informs/reports 0x4000-0x5FFF). The proposed World Model PUBSUB
  extension uses the 0x0E00 / 0x2E00 / 0x4E00 blocks (they are *proposed*, not assigned by
  SAE AS-4JAUS); the standard core messages used on the control channel (heartbeat pulse,
  identification) keep their AS5710 codes.
- `SPECS`: every message's name, class and body fields, used to validate a decoded body.
- `Reason`: the reason codes a `RejectRequest` carries.
- The wire format: an 18-byte header (``>BBHHBBHBBHI``: version, flags with the priority in
  the low 2 bits, code, source id, destination id, sequence, body length) then a msgpack map
  body. `decode` raises only `MessageError`, whose `reason` is the `Reason` to reject with.

docs/jaus-wm-extension.md describes the message set field by field.
"""

from __future__ import annotations

import re
import struct
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from enum import IntEnum
from typing import Any, ClassVar

import msgpack

from wmds.core.errors import ValidationError
from wmds.core.ids import check_key, check_prefix, check_topic, check_value

VERSION = 1
HEADER = struct.Struct(">BBHHBBHBBHI")
HEADER_SIZE = HEADER.size  # 18
MAX_BODY = 8 * 1024 * 1024  # bytes of one body (a local message may carry a snapshot)
SEQ_MODULO = 1 << 16
DETAIL_MAX = 200  # characters of a reject's detail text

# -- ids ---------------------------------------------------------------------------------

SUBSYSTEM_MAX = 65534
NODE_MAX = 254
COMPONENT_MAX = 254
_ID_RE = re.compile(r"(\d{1,5})\.(\d{1,3})\.(\d{1,3})")


class JausIdError(ValidationError):
    """A JAUS id is out of range or badly written."""


@dataclass(frozen=True, order=True, slots=True)
class JausId:
    """A JAUS component address: ``JausId.parse("1.2.3")``, ``str(jid) == "1.2.3"``."""

    subsystem: int
    node: int
    component: int

    def __post_init__(self) -> None:
        for name, value, limit in (
            ("subsystem", self.subsystem, SUBSYSTEM_MAX),
            ("node", self.node, NODE_MAX),
            ("component", self.component, COMPONENT_MAX),
        ):
            if type(value) is not int or not 1 <= value <= limit:
                if (self.subsystem, self.node, self.component) == _BROADCAST_TUPLE:
                    return
                raise JausIdError(
                    f"JAUS id {name} must be an integer in 1..{limit}, got {value!r}"
                    " (0 and the all-ones value are reserved)"
                )

    @classmethod
    def parse(cls, text: str | JausId) -> JausId:
        """'subsystem.node.component', e.g. '1.2.3'."""
        if isinstance(text, JausId):
            return text
        if not isinstance(text, str):
            raise JausIdError(f"a JAUS id is written 'subsystem.node.component', got {text!r}")
        match = _ID_RE.fullmatch(text.strip())
        if match is None:
            raise JausIdError(
                f"JAUS id {text[:40]!r} must be written 'subsystem.node.component' (e.g. '1.2.3')"
            )
        jid = cls(*(int(part) for part in match.groups()))
        if jid.is_broadcast:
            raise JausIdError("the broadcast id 65535.255.255 is not a component's id")
        return jid

    @property
    def is_broadcast(self) -> bool:
        return (self.subsystem, self.node, self.component) == _BROADCAST_TUPLE

    def same_node(self, other: JausId) -> bool:
        return (self.subsystem, self.node) == (other.subsystem, other.node)

    def __str__(self) -> str:
        return f"{self.subsystem}.{self.node}.{self.component}"


_NODE_RE = re.compile(r"(\d{1,5})\.(\d{1,3})(?:\.(\d{1,3}))?")


def parse_node(text: str) -> tuple[int, int]:
    """(subsystem, node) of a node's JAUS address: 'subsystem.node', or a component id of
    that node ('1.2.3'; component 0 is accepted here as 'the node itself')."""
    match = _NODE_RE.fullmatch(text.strip()) if isinstance(text, str) else None
    if match is None:
        raise JausIdError(f"a node's JAUS address is 'subsystem.node', got {text!r}")
    subsystem, node = int(match[1]), int(match[2])
    JausId(subsystem, node, 1)  # range check
    if match[3] is not None and int(match[3]) > COMPONENT_MAX:
        raise JausIdError(f"JAUS id component must be in 0..{COMPONENT_MAX}, got {match[3]}")
    return subsystem, node


_BROADCAST_TUPLE = (0xFFFF, 0xFF, 0xFF)
BROADCAST = JausId(*_BROADCAST_TUPLE)


# -- codes -------------------------------------------------------------------------------


class Code(IntEnum):
    """16-bit message codes. WM PUBSUB codes are proposed; core codes are AS5710's."""

    # World Model PUBSUB extension: commands
    SUBSCRIBE = 0x0E01
    UNSUBSCRIBE = 0x0E02
    PUBLISH = 0x0E03
    # queries
    QUERY_SUBSCRIPTIONS = 0x2E01
    QUERY_SUBSCRIBERS = 0x2E02
    # informs / reports
    CONFIRM_SUBSCRIBE = 0x4E01
    CONFIRM_UNSUBSCRIBE = 0x4E02
    CONFIRM_PUBLISH = 0x4E03
    REJECT_REQUEST = 0x4E0F
    REPORT_PUBLICATION = 0x4E10
    REPORT_SUBSCRIPTIONS = 0x4E11
    REPORT_SUBSCRIBERS = 0x4E12
    # standard JAUS core messages (control channel)
    QUERY_HEARTBEAT_PULSE = 0x2202
    REPORT_HEARTBEAT_PULSE = 0x4202
    QUERY_IDENTIFICATION = 0x2B00
    REPORT_IDENTIFICATION = 0x4B00


class Reason(IntEnum):
    """Why a request was rejected (the `reason` of a RejectRequest)."""

    TRUNCATED_HEADER = 1  # fewer than 18 bytes, or a body shorter than the header says
    BAD_HEADER = 2  # unknown version, trailing bytes, reserved flags, body too large
    UNKNOWN_CODE = 3  # the code is not in the message set
    MALFORMED_BODY = 4  # not a msgpack map, or a field missing, of a wrong type or invalid
    BAD_ADDRESS = 5  # a source or destination id out of range
    UNKNOWN_TOPIC = 6  # the topic is not published on this team
    NOT_PERMITTED = 7  # the permission table does not allow this component this operation
    NOT_SUBSCRIBED = 8  # unsubscribe from a topic the component is not subscribed to
    NOT_A_REQUEST = 9  # a reply or report was sent to the Transport Service
    WRONG_DESTINATION = 10  # a WM message not addressed to this Transport Service
    WRONG_CHANNEL = 11  # a WM message on the control channel, or no control channel attached
    SOURCE_MISMATCH = 12  # the header's source is not the component that sent it
    INVALID_VALUE = 13  # the store refused the key or value (form or size)
    TRANSPORT_FAILURE = 14  # the PUBSUB transport (the node) could not carry it out


class Kind(IntEnum):
    COMMAND = 0
    QUERY = 1
    INFORM = 2


def kind_of(code: int) -> Kind | None:
    """The JAUS class of a code by its range, None outside the three classes."""
    if 0x0000 <= code <= 0x1FFF:
        return Kind.COMMAND
    if 0x2000 <= code <= 0x3FFF:
        return Kind.QUERY
    if 0x4000 <= code <= 0x5FFF:
        return Kind.INFORM
    return None


# -- body fields -------------------------------------------------------------------------


def _text(limit: int = 256) -> Callable[[object], object]:
    def check(value: object) -> object:
        if not isinstance(value, str) or len(value) > limit:
            raise ValidationError(f"must be a string of at most {limit} characters")
        return value

    return check


def _uint(limit: int) -> Callable[[object], object]:
    def check(value: object) -> object:
        if type(value) is not int or not 0 <= value <= limit:
            raise ValidationError(f"must be an integer in 0..{limit}")
        return value

    return check


def _bool(value: object) -> object:
    if not isinstance(value, bool):
        raise ValidationError("must be true or false")
    return value


def _value_or_none(value: object) -> object:
    return None if value is None else check_value(value)


def _topics(value: object) -> object:
    if not isinstance(value, list) or len(value) > 1000:
        raise ValidationError("must be a list of at most 1000 topics")
    for topic in value:
        check_topic(topic)
    return value


def _jaus_text(value: object) -> object:
    if not isinstance(value, str):
        raise ValidationError("must be a JAUS id 'subsystem.node.component'")
    JausId.parse(value)
    return value


def _ids(value: object) -> object:
    if not isinstance(value, list) or len(value) > 1000:
        raise ValidationError("must be a list of at most 1000 JAUS ids")
    for item in value:
        _jaus_text(item)
    return value


def _peers(value: object) -> object:
    if not isinstance(value, list) or len(value) > 1000:
        raise ValidationError("must be a list of at most 1000 nodes")
    for item in value:
        if not isinstance(item, dict) or not all(
            isinstance(item.get(name), str) for name in ("node_id", "name", "jaus_id")
        ):
            raise ValidationError("each node must be a map of node_id, name and jaus_id strings")
    return value


@dataclass(frozen=True, slots=True)
class FieldSpec:
    check: Callable[[object], object]
    required: bool = True
    default: Any = None


@dataclass(frozen=True, slots=True)
class MessageSpec:
    code: Code
    name: str
    fields: Mapping[str, FieldSpec] = field(default_factory=dict)

    @property
    def kind(self) -> Kind:
        kind = kind_of(self.code)
        assert kind is not None
        return kind

    @property
    def wm(self) -> bool:
        """True for the World Model PUBSUB extension, False for standard JAUS messages."""
        return (self.code & 0x0F00) == 0x0E00


_TOPIC = FieldSpec(check_topic)
_SEQ = FieldSpec(_uint(SEQ_MODULO - 1))
_KEY = FieldSpec(check_key)

SPECS: dict[int, MessageSpec] = {
    spec.code: spec
    for spec in (
        MessageSpec(
            Code.SUBSCRIBE,
            "Subscribe",
            {
                "topic": _TOPIC,
                "prefix": FieldSpec(check_prefix, required=False, default="/"),
                "initial": FieldSpec(_bool, required=False, default=True),
            },
        ),
        MessageSpec(Code.UNSUBSCRIBE, "Unsubscribe", {"topic": _TOPIC}),
        MessageSpec(
            Code.PUBLISH,
            "Publish",
            {"topic": _TOPIC, "key": _KEY, "value": FieldSpec(_value_or_none)},
        ),
        MessageSpec(Code.QUERY_SUBSCRIPTIONS, "QuerySubscriptions"),
        MessageSpec(Code.QUERY_SUBSCRIBERS, "QuerySubscribers", {"topic": _TOPIC}),
        MessageSpec(
            Code.CONFIRM_SUBSCRIBE, "ConfirmSubscribe", {"topic": _TOPIC, "request_seq": _SEQ}
        ),
        MessageSpec(
            Code.CONFIRM_UNSUBSCRIBE,
            "ConfirmUnsubscribe",
            {"topic": _TOPIC, "request_seq": _SEQ},
        ),
        MessageSpec(
            Code.CONFIRM_PUBLISH,
            "ConfirmPublish",
            {"topic": _TOPIC, "key": _KEY, "request_seq": _SEQ},
        ),
        MessageSpec(
            Code.REJECT_REQUEST,
            "RejectRequest",
            {
                "request_code": FieldSpec(_uint(0xFFFF)),
                "request_seq": _SEQ,
                "reason": FieldSpec(_uint(255)),
                "detail": FieldSpec(_text(DETAIL_MAX), required=False, default=""),
            },
        ),
        MessageSpec(
            Code.REPORT_PUBLICATION,
            "ReportPublication",
            {
                "topic": _TOPIC,
                "key": _KEY,
                "value": FieldSpec(_value_or_none),
                "origin": FieldSpec(_text(64)),
                "local": FieldSpec(_bool),
                "conflict": FieldSpec(_bool, required=False, default=False),
            },
        ),
        MessageSpec(
            Code.REPORT_SUBSCRIPTIONS, "ReportSubscriptions", {"topics": FieldSpec(_topics)}
        ),
        MessageSpec(
            Code.REPORT_SUBSCRIBERS,
            "ReportSubscribers",
            {"topic": _TOPIC, "nodes": FieldSpec(_peers), "local": FieldSpec(_ids)},
        ),
        MessageSpec(Code.QUERY_HEARTBEAT_PULSE, "QueryHeartbeatPulse"),
        MessageSpec(Code.REPORT_HEARTBEAT_PULSE, "ReportHeartbeatPulse"),
        MessageSpec(
            Code.QUERY_IDENTIFICATION,
            "QueryIdentification",
            {"query_type": FieldSpec(_uint(255), required=False, default=4)},
        ),
        MessageSpec(
            Code.REPORT_IDENTIFICATION,
            "ReportIdentification",
            {
                "query_type": FieldSpec(_uint(255)),
                "type": FieldSpec(_uint(0xFFFF)),
                "identification": FieldSpec(_text(255)),
            },
        ),
    )
}

# The request each reply answers (its code), for matching replies to requests.
REPLIES: dict[int, frozenset[int]] = {
    Code.SUBSCRIBE: frozenset({Code.CONFIRM_SUBSCRIBE, Code.REJECT_REQUEST}),
    Code.UNSUBSCRIBE: frozenset({Code.CONFIRM_UNSUBSCRIBE, Code.REJECT_REQUEST}),
    Code.PUBLISH: frozenset({Code.CONFIRM_PUBLISH, Code.REJECT_REQUEST}),
    Code.QUERY_SUBSCRIPTIONS: frozenset({Code.REPORT_SUBSCRIPTIONS, Code.REJECT_REQUEST}),
    Code.QUERY_SUBSCRIBERS: frozenset({Code.REPORT_SUBSCRIBERS, Code.REJECT_REQUEST}),
    Code.QUERY_HEARTBEAT_PULSE: frozenset({Code.REPORT_HEARTBEAT_PULSE, Code.REJECT_REQUEST}),
    Code.QUERY_IDENTIFICATION: frozenset({Code.REPORT_IDENTIFICATION, Code.REJECT_REQUEST}),
}


# -- messages ----------------------------------------------------------------------------


class MessageError(Exception):
    """A message cannot be decoded or encoded; `reason` is the code to reject it with.

    `code`, `source` and `seq` are what could be read of the header (None when not even that).
    """

    def __init__(
        self,
        reason: Reason,
        detail: str,
        *,
        code: int | None = None,
        source: JausId | None = None,
        seq: int | None = None,
    ) -> None:
        super().__init__(f"{reason.name}: {detail}")
        self.reason = reason
        self.detail = detail[:DETAIL_MAX]
        self.code = code
        self.source = source
        self.seq = seq


@dataclass(frozen=True, slots=True)
class Message:
    """One JAUS-style message. `body` holds the fields of its `SPECS` entry (defaults filled)."""

    code: int
    source: JausId
    destination: JausId
    seq: int = 0
    body: Mapping[str, Any] = field(default_factory=dict)
    priority: int = 1  # 0 low, 1 normal, 2 high, 3 safety critical (JAUS priorities)

    PRIORITIES: ClassVar[range] = range(4)

    @property
    def spec(self) -> MessageSpec | None:
        return SPECS.get(self.code)

    @property
    def name(self) -> str:
        spec = self.spec
        return spec.name if spec is not None else f"Unknown(0x{self.code:04X})"

    def __getitem__(self, name: str) -> Any:
        return self.body[name]

    def __repr__(self) -> str:
        return (
            f"{self.name}({self.source} -> {self.destination} #{self.seq}"
            f"{', ' if self.body else ''}{', '.join(f'{k}={v!r}' for k, v in self.body.items())})"
        )


def make(
    code: int,
    source: JausId | str,
    destination: JausId | str,
    seq: int = 0,
    priority: int = 1,
    **body: Any,
) -> Message:
    """A checked message: ``make(Code.SUBSCRIBE, "1.1.5", "1.1.1", topic="pois")``.

    Raises `MessageError` (MALFORMED_BODY, UNKNOWN_CODE) for a body that would not decode.
    """
    src = JausId.parse(source) if isinstance(source, str) else source
    dst = JausId.parse(destination) if isinstance(destination, str) else destination
    spec = SPECS.get(code)
    if spec is None:
        raise MessageError(Reason.UNKNOWN_CODE, f"no message has code 0x{code:04X}", code=code)
    return Message(code, src, dst, seq % SEQ_MODULO, check_body(spec, body), priority)


def check_body(spec: MessageSpec, body: Mapping[str, Any]) -> dict[str, Any]:
    """The body with defaults filled in, or `MessageError` naming the bad field."""
    for name in body:
        if name not in spec.fields:
            raise MessageError(
                Reason.MALFORMED_BODY, f"{spec.name} has no field {name!r}", code=spec.code
            )
    checked: dict[str, Any] = {}
    for name, fspec in spec.fields.items():
        if name not in body:
            if fspec.required:
                raise MessageError(
                    Reason.MALFORMED_BODY, f"{spec.name} needs field {name!r}", code=spec.code
                )
            checked[name] = fspec.default
            continue
        try:
            checked[name] = fspec.check(body[name])
        except ValidationError as exc:
            raise MessageError(
                Reason.MALFORMED_BODY, f"{spec.name}.{name}: {exc}", code=spec.code
            ) from None
    return checked


def encode(message: Message) -> bytes:
    """The wire form: the 18-byte header then the msgpack body (empty when no fields)."""
    if message.priority not in Message.PRIORITIES:
        raise MessageError(Reason.BAD_HEADER, f"priority must be 0..3, got {message.priority}")
    try:
        body = msgpack.packb(dict(message.body), use_bin_type=True) if message.body else b""
    except (TypeError, ValueError, OverflowError) as exc:
        raise MessageError(
            Reason.MALFORMED_BODY, f"body cannot be encoded: {exc}", code=message.code
        ) from None
    if len(body) > MAX_BODY:
        raise MessageError(Reason.BAD_HEADER, f"body of {len(body)} bytes exceeds {MAX_BODY}")
    s, d = message.source, message.destination
    header = HEADER.pack(
        VERSION,
        message.priority,
        message.code,
        s.subsystem,
        s.node,
        s.component,
        d.subsystem,
        d.node,
        d.component,
        message.seq % SEQ_MODULO,
        len(body),
    )
    return header + body


def peek_header(data: bytes) -> tuple[int, JausId | None, JausId | None, int] | None:
    """(code, source, destination, seq) of a header, ids None when out of range; None if short."""
    if len(data) < HEADER_SIZE:
        return None
    _, _, code, ss, sn, sc, ds, dn, dc, seq, _ = HEADER.unpack_from(data)
    return code, _id_or_none(ss, sn, sc), _id_or_none(ds, dn, dc), seq


def _id_or_none(subsystem: int, node: int, component: int) -> JausId | None:
    try:
        return JausId(subsystem, node, component)
    except JausIdError:
        return None


def decode(data: bytes, max_body: int = MAX_BODY) -> Message:
    """Decode and validate one message; raises only `MessageError`."""
    if not isinstance(data, bytes | bytearray | memoryview):
        raise MessageError(Reason.TRUNCATED_HEADER, "a message is bytes")
    data = bytes(data)
    if len(data) < HEADER_SIZE:
        raise MessageError(
            Reason.TRUNCATED_HEADER, f"{len(data)} bytes: the header alone is {HEADER_SIZE}"
        )
    version, flags, code, ss, sn, sc, ds, dn, dc, seq, length = HEADER.unpack_from(data)
    source = _id_or_none(ss, sn, sc)
    context: dict[str, Any] = {"code": code, "source": source, "seq": seq}
    if version != VERSION:
        raise MessageError(Reason.BAD_HEADER, f"version {version}, expected {VERSION}", **context)
    if flags & ~0x03:
        raise MessageError(Reason.BAD_HEADER, f"reserved flag bits set: 0x{flags:02X}", **context)
    if length > max_body:
        raise MessageError(
            Reason.BAD_HEADER, f"body of {length} bytes exceeds {max_body}", **context
        )
    if len(data) < HEADER_SIZE + length:
        raise MessageError(
            Reason.TRUNCATED_HEADER,
            f"header announces a {length}-byte body, {len(data) - HEADER_SIZE} follow",
            **context,
        )
    if len(data) > HEADER_SIZE + length:
        raise MessageError(
            Reason.BAD_HEADER,
            f"{len(data) - HEADER_SIZE - length} bytes follow the announced body",
            **context,
        )
    if source is None or source.is_broadcast:
        raise MessageError(Reason.BAD_ADDRESS, f"source id {ss}.{sn}.{sc} out of range", **context)
    destination = _id_or_none(ds, dn, dc)
    if destination is None:
        raise MessageError(
            Reason.BAD_ADDRESS, f"destination id {ds}.{dn}.{dc} out of range", **context
        )
    spec = SPECS.get(code)
    if spec is None:
        raise MessageError(Reason.UNKNOWN_CODE, f"no message has code 0x{code:04X}", **context)
    raw = data[HEADER_SIZE:]
    if raw:
        try:
            body = msgpack.unpackb(raw, raw=False, strict_map_key=True)
        except Exception as exc:
            raise MessageError(
                Reason.MALFORMED_BODY, f"{spec.name} body is not msgpack: {exc}", **context
            ) from None
        if not isinstance(body, dict):
            raise MessageError(Reason.MALFORMED_BODY, f"{spec.name} body must be a map", **context)
    else:
        body = {}
    try:
        checked = check_body(spec, body)
    except MessageError as exc:
        raise MessageError(exc.reason, exc.detail, **context) from None
    return Message(code, source, destination, seq, checked, flags & 0x03)


def reject(
    request_code: int,
    request_seq: int,
    reason: Reason,
    detail: str,
    *,
    source: JausId,
    destination: JausId,
    seq: int = 0,
    priority: int = 1,
) -> Message:
    """A RejectRequest answering a request (by its code and sequence number)."""
    return Message(
        Code.REJECT_REQUEST,
        source,
        destination,
        seq % SEQ_MODULO,
        {
            "request_code": request_code & 0xFFFF,
            "request_seq": request_seq % SEQ_MODULO,
            "reason": int(reason),
            "detail": detail[:DETAIL_MAX],
        },
        priority,
    )
