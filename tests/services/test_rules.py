"""The team's rules (`wmds.services.rules.team_rules`): who may write what, key by key."""

from __future__ import annotations

from wmds.security.team_policy import Member
from wmds.services import ontology as o
from wmds.services.rules import team_rules

COMMANDER = Member("cmd-1", "commander", "commander")
OPERATOR = Member("op-1", "operator-1", "operator", robot="mapper-1")
OTHER_OPERATOR = Member("op-2", "operator-2", "operator", robot="surveyor-1")
MAPPER = Member("mapper-1", "mapper", "robot")
ANALYST = Member("an-1", "analyst", "analyst")
GATEWAY = Member("cot", "cot", "gateway")


def test_commander_only_keys() -> None:
    for topic, key, value in (
        (o.OPERATION, "/state", {"running": True}),
        (o.OPERATION, "/command", {"holder": "op-1"}),
        (o.POIS, "/pois/p1", {"label": "door"}),
    ):
        assert team_rules(COMMANDER, topic, key, value) is None
        for other in (OPERATOR, MAPPER, ANALYST):
            why = team_rules(other, topic, key, value)
            assert why is not None and "only the commander" in why


def test_own_keys_and_the_commander_clearing_an_alert() -> None:
    assert team_rules(OPERATOR, o.POSITIONS, "/nodes/op-1/location", {"x": 0}) is None
    assert team_rules(OPERATOR, o.POSITIONS, "/nodes/cmd-1/location", {"x": 0}) is not None
    assert team_rules(OPERATOR, o.ALERTS, "/nodes/op-1/alert", {"active": True}) is None
    assert team_rules(OPERATOR, o.ALERTS, "/nodes/op-2/alert", {"active": True}) is not None
    assert team_rules(COMMANDER, o.ALERTS, "/nodes/op-1/alert", {"active": False}) is None
    assert team_rules(COMMANDER, o.ALERTS, "/nodes/op-1/alert", {"active": True}) is not None


def test_a_member_s_info_names_its_certificate_s_name_and_role() -> None:
    info = {"name": "operator-1", "role": "operator", "jaus_id": "1.2.1"}
    assert team_rules(OPERATOR, o.TEAM, "/nodes/op-1/info", info) is None
    assert team_rules(OPERATOR, o.TEAM, "/nodes/op-1/info", None) is None  # its own delete
    boss = {**info, "name": "commander", "role": "commander"}
    why = team_rules(OPERATOR, o.TEAM, "/nodes/op-1/info", boss)
    assert why is not None and "not its certificate's" in why
    assert team_rules(OPERATOR, o.TEAM, "/nodes/op-1/info", {**info, "role": "commander"})
    assert team_rules(OPERATOR, o.TEAM, "/nodes/cmd-1/info", info) is not None


def test_robot_commands_and_teleop() -> None:
    command = "/robots/mapper-1/command"
    velocity = "/robots/mapper-1/velocity"
    assert team_rules(OPERATOR, o.COMMANDS, command, {"kind": "stop"}) is None
    assert team_rules(COMMANDER, o.COMMANDS, command, {"kind": "stop"}) is None
    assert team_rules(OTHER_OPERATOR, o.COMMANDS, command, {"kind": "stop"}) is not None
    assert team_rules(OPERATOR, o.TELEOP, velocity, {"v": 0.1}) is None
    assert team_rules(COMMANDER, o.TELEOP, velocity, {"v": 0.1}) is not None
    assert team_rules(MAPPER, o.COMMANDS, "/robots/mapper-1/ack", {"state": "done"}) is None
    assert team_rules(OPERATOR, o.COMMANDS, "/robots/mapper-1/ack", {"state": "done"})


def test_free_form_topics_are_open_and_unknown_keys_of_the_ontology_are_not() -> None:
    assert team_rules(ANALYST, "notes", "/anything", {"x": 1}) is None
    assert team_rules(COMMANDER, o.POIS, "/not/a/poi/key", {"x": 1}) is not None


def test_a_gateway_speaks_only_for_the_tak_users_it_brings_in() -> None:
    info = {"name": "VIPER", "role": "tak", "jaus_id": "1.9.1"}
    assert team_rules(GATEWAY, o.TEAM, "/nodes/tak-0123abcd/info", info) is None
    assert team_rules(GATEWAY, o.TEAM, "/nodes/tak-0123abcd/info", None) is None  # gone
    why = team_rules(GATEWAY, o.TEAM, "/nodes/tak-0123abcd/info", {**info, "role": "commander"})
    assert why is not None and "role 'commander', not 'tak'" in why
    assert team_rules(GATEWAY, o.POSITIONS, "/nodes/tak-0123abcd/location", {"x": 0}) is None
    assert team_rules(GATEWAY, o.ALERTS, "/nodes/tak-0123abcd/alert", {"active": True}) is None
    # ... never for a member of the team, nor for a tak-* node when it is not a gateway
    assert team_rules(GATEWAY, o.POSITIONS, "/nodes/op-1/location", {"x": 0}) is not None
    assert team_rules(GATEWAY, o.ALERTS, "/nodes/op-1/alert", {"active": True}) is not None
    assert team_rules(GATEWAY, o.TEAM, "/nodes/op-1/info", {**info, "role": "operator"})
    assert team_rules(OPERATOR, o.POSITIONS, "/nodes/tak-0123abcd/location", {"x": 0})
    assert team_rules(GATEWAY, o.POIS, "/pois/p1", {"label": "door"}) is not None


def test_proposals_come_from_a_gateway_and_the_commander_settles_them() -> None:
    proposal = {"x": 1.0, "y": 2.0, "label": "cache"}
    assert team_rules(GATEWAY, o.POIS, "/proposals/tak-1", proposal) is None
    assert team_rules(GATEWAY, o.POIS, "/proposals/tak-1", None) is None
    assert team_rules(COMMANDER, o.POIS, "/proposals/tak-1", None) is None  # accepted, dismissed
    assert team_rules(COMMANDER, o.POIS, "/proposals/tak-1", proposal) is not None
    for other in (OPERATOR, MAPPER, ANALYST):
        assert team_rules(other, o.POIS, "/proposals/tak-1", None) is not None


def test_the_origin_is_set_by_the_commander_or_a_gateway() -> None:
    origin = {"lat": 48.0, "lon": 2.0}
    assert team_rules(COMMANDER, o.OPERATION, "/origin", origin) is None
    assert team_rules(GATEWAY, o.OPERATION, "/origin", origin) is None
    assert team_rules(OPERATOR, o.OPERATION, "/origin", origin) is not None
    assert team_rules(GATEWAY, o.OPERATION, "/state", {"running": True}) is not None
