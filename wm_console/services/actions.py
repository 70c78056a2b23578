"""The console's one action registry: every action a person can take, in one table.

An `Action` is what a key does on a role's screen: its screen action (``action_<name>`` of
the role's screen, Textual's action syntax, e.g. ``tab('pois')``), the keys bound to it, its
title and help, whether the footer shows it, and the `Permission` the session checks before
it writes anything. From this one table come the session's permissions (`PERMISSIONS`), each
role screen's key bindings (`wm_console.roles.base.role_bindings`), the command palette's
entries and the help screen's rows: they cannot disagree.

A `Permission` is a world model action of the seed's Table 1: the roles that may take it,
whether it needs command held ("Assume Command enables the commander functionality"), and
what it does, for the refusal message. An action without a permission (help, a tab, opening
a viewer) only changes what this console shows; its roles are given with it. An action's
roles may narrow its permission's (the commander's Delete removes a POI or an annotation,
whichever list is shown; the analyst's only an annotation).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

from wm_console.services.models import ROLES, ConsoleRole

ALL: frozenset[ConsoleRole] = frozenset(ROLES)
COMMANDER: frozenset[ConsoleRole] = frozenset({"commander"})
OPERATOR: frozenset[ConsoleRole] = frozenset({"operator"})
ANALYST: frozenset[ConsoleRole] = frozenset({"analyst"})
EDITORS: frozenset[ConsoleRole] = frozenset({"commander", "analyst"})


class Permission(NamedTuple):
    """Who may do a world model action, and whether it needs command held."""

    roles: frozenset[ConsoleRole]
    needs_command: bool  # the commander must hold command (the others' roles never do)
    what: str  # "designate a POI": the refusal says "only the commander ... can <what>"


@dataclass(frozen=True, slots=True)
class Action:
    """One action of a role's screen."""

    action: str  # the screen's action: ``action_<name>``, arguments in Textual's syntax
    title: str  # as the palette and the help show it
    keys: str  # Textual key names, comma separated ("question_mark,f1")
    help: str
    label: str = ""  # the key as people read it ("?"), default: `keys` made readable
    footer: str = ""  # the footer's short label; "" keeps the action out of the footer
    permission: str = ""  # the `PERMISSIONS` entry the session checks; "" for view actions
    roles: frozenset[ConsoleRole] = frozenset()  # who has it (default: its permission's roles)

    def roles_allowed(self) -> frozenset[ConsoleRole]:
        if self.roles or not self.permission:
            return self.roles
        return PERMISSIONS[self.permission].roles

    @property
    def key(self) -> str:
        """The keys as people read them ("? / F1", "w / ctrl+up")."""
        return self.label or " / ".join(_readable(k) for k in self.keys.split(","))


PERMISSIONS: dict[str, Permission] = {
    "update_position": Permission(ALL, False, "update their position"),
    "start_alert": Permission(ALL, False, "start an alert"),
    "clear_own_alert": Permission(ALL, False, "clear their alert"),
    "assume_command": Permission(COMMANDER, False, "assume command"),
    "release_command": Permission(COMMANDER, True, "release command"),
    "clear_all_alerts": Permission(COMMANDER, True, "clear all alerts"),
    "start_operation": Permission(COMMANDER, True, "start the operation"),
    "stop_operation": Permission(COMMANDER, True, "stop the operation"),
    "designate_poi": Permission(COMMANDER, True, "designate a POI"),
    "remove_poi": Permission(COMMANDER, True, "remove a POI"),
    "store_object_from_snapshot": Permission(COMMANDER, True, "store an object of interest"),
    "accept_proposal": Permission(COMMANDER, True, "accept a POI proposed on TAK"),
    "dismiss_proposal": Permission(COMMANDER, True, "dismiss a POI proposed on TAK"),
    "goto_poi": Permission(OPERATOR, False, "send a robot to a POI"),
    "take_snapshot": Permission(OPERATOR, False, "command a snapshot"),
    "explore": Permission(OPERATOR, False, "send a robot exploring"),
    "teleop": Permission(OPERATOR, False, "teleoperate a robot"),
    "stop_robot": Permission(OPERATOR, False, "stop a robot"),
    "set_initial_pose": Permission(OPERATOR, False, "set a robot's initial pose"),
    "update_object": Permission(EDITORS, False, "edit an object of interest"),
    "resolve_object": Permission(EDITORS, False, "resolve an object's concurrent versions"),
    "annotate": Permission(EDITORS, True, "annotate the map"),
    "remove_annotation": Permission(EDITORS, True, "remove an annotation"),
}

ACTIONS: tuple[Action, ...] = (
    # -- everyone
    Action("update_position", "Update Position", "u", "pick your position on the map",
           permission="update_position"),
    Action("start_alert", "Start Alert", "r", "raise an alert, with a reason", footer="Alert",
           permission="start_alert"),
    Action("clear_alert", "Clear own alert", "R", "clear your alert",
           permission="clear_own_alert"),
    Action("help", "Help", "question_mark,f1", "every key of this screen", label="? / F1",
           footer="Help", roles=ALL),
    # -- the commander
    Action("assume_command", "Assume Command", "a", "enable the commander's actions",
           footer="Assume", permission="assume_command"),
    Action("release_command", "Release command", "A", "let another commander take it",
           permission="release_command"),
    Action("start_operation", "Start Operation", "o", "every indicator turns green",
           footer="Start op", permission="start_operation"),
    Action("stop_operation", "Stop Operation", "x", "every indicator turns red",
           footer="Stop op", permission="stop_operation"),
    Action("designate_poi", "Designate POI", "p", "pick a point on the map, label it",
           footer="POI", permission="designate_poi"),
    Action("accept_proposal", "Accept TAK proposal", "y",
           "the TAK proposal selected in the POI list (1) becomes a POI",
           permission="accept_proposal"),
    Action("dismiss_proposal", "Dismiss TAK proposal", "d",
           "drop the TAK proposal selected in the POI list (1)", permission="dismiss_proposal"),
    Action("remove_selected", "Remove POI or annotation", "delete",
           "remove the POI (1) or the annotation (4) selected in the list", roles=COMMANDER),
    Action("open_snapshot", "Open snapshot", "v", "view the selected snapshot", roles=COMMANDER),
    Action("mark_object", "Mark object of interest", "m", "store the selected snapshot",
           permission="store_object_from_snapshot"),
    Action("clear_all_alerts", "Clear all alerts", "C", "clear every active alert",
           permission="clear_all_alerts"),
    Action("tab('pois')", "POIs list", "1", "show the POIs", roles=COMMANDER),
    Action("tab('snapshots')", "Snapshots list", "2", "show the snapshots", roles=COMMANDER),
    Action("tab('objects')", "Stored objects", "3", "show the stored objects", roles=COMMANDER),
    Action("tab('annotations')", "Annotations list", "4", "show the annotations",
           roles=COMMANDER),
    # -- the commander's share of what the analyst does too
    Action("resolve", "Resolve conflict", "c", "the selected object's versions",
           permission="resolve_object", roles=COMMANDER),
    Action("annotate", "Annotate the map", "n", "a cell or region: hazard, blocked, text",
           permission="annotate", roles=COMMANDER),
    # -- the analyst
    Action("edit_object", "Open object", "e", "view and edit the selected object",
           label="Enter / e", footer="Open", permission="update_object", roles=ANALYST),
    Action("resolve", "Resolve conflict", "c", "the selected object's versions",
           footer="Conflict", permission="resolve_object", roles=ANALYST),
    Action("annotate", "Annotate the map", "n", "a cell or region: hazard, blocked, text",
           footer="Annotate", permission="annotate", roles=ANALYST),
    Action("remove_annotation", "Remove annotation", "delete", "the one selected (3)",
           permission="remove_annotation", roles=ANALYST),
    Action("tab('objects')", "Stored objects", "1", "show the stored objects", roles=ANALYST),
    Action("tab('map')", "Map", "2", "show the map", roles=ANALYST),
    Action("tab('annotations')", "Annotations", "3", "show the annotations", roles=ANALYST),
    # -- the operator
    Action("drive('forward')", "Teleop: faster", "w,ctrl+up", "more forward speed",
           permission="teleop"),
    Action("drive('back')", "Teleop: slower", "s,ctrl+down", "less speed, then back",
           permission="teleop"),
    Action("drive('left')", "Teleop: turn left", "a,ctrl+left", "turn left more",
           permission="teleop"),
    Action("drive('right')", "Teleop: turn right", "d,ctrl+right", "turn right more",
           permission="teleop"),
    Action("stop_robot", "Stop robot", "space", "zero velocity and a stop command",
           footer="Stop", permission="stop_robot"),
    Action("goto_poi", "Go to POI", "g", "send the robot to the POI selected in the list",
           footer="Go POI", permission="goto_poi"),
    Action("explore", "Explore", "e", "the mapper explores until driven or stopped",
           footer="Explore", permission="explore"),
    Action("snapshot", "Take snapshot", "n", "command the robot to take a snapshot",
           footer="Snap", permission="take_snapshot"),
    Action("initial_pose", "Initial pose", "i", "enter the robot's pose on the map",
           permission="set_initial_pose"),
)  # fmt: skip


def actions_for(role: ConsoleRole) -> list[Action]:
    """The actions of `role`'s screen: the role's own first, then everyone's, each in the
    registry's order (the help's and the palette's order)."""
    mine = [a for a in ACTIONS if role in a.roles_allowed()]
    return sorted(mine, key=lambda a: a.roles_allowed() == ALL)


_READABLE = {"question_mark": "?", "space": "Space", "delete": "Delete", "enter": "Enter"}


def _readable(key: str) -> str:
    return _READABLE.get(key, key.upper() if key.startswith("f") and key[1:].isdigit() else key)
