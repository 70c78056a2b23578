"""Who may write what in the team ontology: the authority model of Table 1 of the seed.

`team_rules(writer, topic, key, value)` is the `wmds.security.team_policy.Rules` of a team with
an authority: None when the verified `writer` (its role, its member id, the robot it commands)
may write `value` (None: a delete) at `key`, else one line saying why not. Every node applies
it to every record, so the verdict depends only on the record and the writer's certificate.

| topic | keys | who may write |
|---|---|---|
| team | ``/nodes/<node>/info`` | the member named (its own), with its certificate's name and role |
| positions | ``/nodes/<node>/location`` | the member named |
| alerts | ``/nodes/<node>/alert`` | the member named; the commander clears it (``active`` false) |
| operation | ``/state``, ``/command`` | the commander |
| operation | ``/origin`` | the commander or a gateway |
| pois | ``/pois/<id>`` | the commander |
| pois | ``/proposals/<id>`` | a gateway; the commander deletes them (accepted or dismissed) |
| commands | ``/robots/<robot>/command`` | the operator bound to the robot, or the commander |
| commands | ``/robots/<robot>/ack``, ``/status`` | the robot named |
| teleop | ``/robots/<robot>/velocity`` | the operator bound to the robot |
| map | ``/meta``, ``/tiles/<tx>/<ty>`` | robots |
| snapshots | ``/snapshots/<id>`` | robots |
| objects | ``/objects/<id>`` | the commander and the analyst |
| annotations | ``/annotations/<id>`` | every member |

A gateway writes the info (role ``tak``), location and alert of the TAK users it brings in
(``/nodes/tak-*/...``; no certificate names a ``tak-*`` member).

A key of an ontology topic that matches none of its patterns is refused; topics outside the
ontology stay open to every member (free-form, as the seed intends). Certificates and
revocations (``team`` ``/members/...``) are judged by the policy itself.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Protocol

from wmds.services import ontology as o


class Writer(Protocol):
    """What the rules read of a verified writer (`wmds.security.team_policy.Member`)."""

    @property
    def id(self) -> str: ...

    @property
    def name(self) -> str: ...

    @property
    def role(self) -> str: ...

    @property
    def robot(self) -> str: ...


Check = Callable[[Writer, dict[str, str], object], str | None]

COMMANDER = "commander"
GATEWAY = "gateway"
TAK = "tak"
ROBOTS = frozenset({"robot", "sim"})


def _for_tak(writer: Writer, node: str) -> bool:
    """A gateway speaks for the TAK users it brings in: node ids ``tak-*``, which no
    certificate may name (`wmds.security.authority`)."""
    return writer.role == GATEWAY and node.startswith(o.TAK_PREFIX)


def _own(param: str) -> Check:
    def check(writer: Writer, params: dict[str, str], value: object) -> str | None:
        if params[param] == writer.id or _for_tak(writer, params[param]):
            return None
        return f"only {params[param]} writes its own {{what}}"

    return check


def _roles(*roles: str) -> Check:
    allowed = frozenset(roles)

    def check(writer: Writer, params: dict[str, str], value: object) -> str | None:
        if writer.role in allowed:
            return None
        return f"only the {' or the '.join(sorted(allowed))} writes {{what}}"

    return check


def _info(writer: Writer, params: dict[str, str], value: object) -> str | None:
    if _for_tak(writer, params["node"]):
        if isinstance(value, dict) and value.get("role") != TAK:
            return f"{{what}} of a TAK user names role {value.get('role')!r}, not {TAK!r}"
        return None
    if params["node"] != writer.id:
        return f"only {params['node']} writes its own {{what}}"
    if isinstance(value, dict):  # (a delete carries none)
        for field in ("name", "role"):
            if value.get(field) != getattr(writer, field):
                return (
                    f"{{what}} names {field} {value.get(field)!r}, not its certificate's"
                    f" ({getattr(writer, field)!r})"
                )
    return None


def _alert(writer: Writer, params: dict[str, str], value: object) -> str | None:
    if params["node"] == writer.id or _for_tak(writer, params["node"]):
        return None
    if writer.role == COMMANDER and isinstance(value, dict) and value.get("active") is False:
        return None
    return f"only {params['node']} raises its own {{what}}; the commander may clear it"


def _command(writer: Writer, params: dict[str, str], value: object) -> str | None:
    if writer.role == COMMANDER or (writer.role == "operator" and writer.robot == params["robot"]):
        return None
    return f"only the operator bound to {params['robot']}, or the commander, writes {{what}}"


def _teleop(writer: Writer, params: dict[str, str], value: object) -> str | None:
    if writer.role == "operator" and writer.robot == params["robot"]:
        return None
    return f"only the operator bound to {params['robot']} writes {{what}}"


def _robot_own(writer: Writer, params: dict[str, str], value: object) -> str | None:
    if params["robot"] == writer.id:
        return None
    return f"only the robot {params['robot']} writes its {{what}}"


def _proposal(writer: Writer, params: dict[str, str], value: object) -> str | None:
    if writer.role == GATEWAY or (writer.role == COMMANDER and value is None):
        return None
    return "only a gateway proposes {what}; the commander accepts or dismisses them"


def _anyone(writer: Writer, params: dict[str, str], value: object) -> str | None:
    return None


RULES: dict[tuple[str, str], tuple[Check, str]] = {
    (o.TEAM, "/nodes/<node>/info"): (_info, "info"),
    (o.POSITIONS, "/nodes/<node>/location"): (_own("node"), "location"),
    (o.ALERTS, "/nodes/<node>/alert"): (_alert, "alert"),
    (o.OPERATION, "/state"): (_roles(COMMANDER), "the operation state"),
    (o.OPERATION, "/command"): (_roles(COMMANDER), "the command holder"),
    (o.OPERATION, "/origin"): (_roles(COMMANDER, GATEWAY), "the map's origin on the earth"),
    (o.POIS, "/pois/<id>"): (_roles(COMMANDER), "POIs"),
    (o.POIS, "/proposals/<id>"): (_proposal, "POIs from outside the team"),
    (o.COMMANDS, "/robots/<robot>/command"): (_command, "the robot's commands"),
    (o.COMMANDS, "/robots/<robot>/ack"): (_robot_own, "acks"),
    (o.COMMANDS, "/robots/<robot>/status"): (_robot_own, "status"),
    (o.TELEOP, "/robots/<robot>/velocity"): (_teleop, "teleoperation"),
    (o.MAP, "/meta"): (_roles(*ROBOTS), "the map"),
    (o.MAP, "/tiles/<tx>/<ty>"): (_roles(*ROBOTS), "the map"),
    (o.SNAPSHOTS, "/snapshots/<id>"): (_roles(*ROBOTS), "snapshots"),
    (o.OBJECTS, "/objects/<id>"): (_roles(COMMANDER, "analyst"), "objects of interest"),
    (o.ANNOTATIONS, "/annotations/<id>"): (_anyone, "annotations"),
}
_missing = set(o.SCHEMAS) - set(RULES)
assert not _missing, f"every key pattern of the ontology needs a rule: {sorted(_missing)}"


def team_rules(writer: Writer, topic: str, key: str, value: object) -> str | None:
    """None when `writer` may write `value` (None: a delete) at `key` of `topic`, else why."""
    if topic not in o.TOPICS:
        return None
    try:
        found = o.match(topic, key)
    except o.OntologyError as exc:
        return str(exc)
    check, what = RULES[(topic, found.pattern)]
    why = check(writer, dict(found.params), value)
    return None if why is None else f"{topic} {key}: " + why.format(what=what)
