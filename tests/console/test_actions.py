"""The action registry (`wm_console.services.actions`) is the one table of the console's
actions: the session's permissions, each role screen's bindings, its help and its palette are
made from it, so they agree by construction; these tests check what construction can't (a key
bound twice, an action without a method, a permission no key reaches)."""

from __future__ import annotations

from typing import Any

import pytest

from tests.console.fakes import FakeStore, help_shown
from wm_console.app import ConsoleApp
from wm_console.roles import AnalystScreen, CommanderScreen, OperatorScreen
from wm_console.roles.base import RoleCommands, RoleScreen
from wm_console.services import ActionRefused, ConsoleSession
from wm_console.services.actions import ACTIONS, PERMISSIONS, actions_for
from wm_console.services.models import ROLES
from wm_console.widgets.mapview import MapView

SCREENS: dict[str, type[RoleScreen]] = {
    "commander": CommanderScreen,
    "operator": OperatorScreen,
    "analyst": AnalystScreen,
}


def keys_of(bindings: Any) -> list[tuple[str, str]]:
    return [(k.strip(), b.action) for b in bindings for k in b.key.split(",")]


@pytest.mark.parametrize("role", ROLES)
def test_a_role_screen_binds_exactly_the_registry_keys_once(role: str) -> None:
    screen = SCREENS[role]
    bound = keys_of(screen.BINDINGS) + keys_of(RoleScreen.BINDINGS)
    keys = [k for k, _ in bound]
    assert len(keys) == len(set(keys)), sorted(k for k in keys if keys.count(k) > 1)
    registry = {(k, a.action) for a in actions_for(role) for k in a.keys.split(",")}
    assert registry <= set(bound)
    assert set(keys_of(screen.BINDINGS)) == registry  # nothing bound beside the registry
    map_keys = {k for k, _ in keys_of(MapView.BINDINGS)} - {"enter"}  # Enter: see choose
    assert not map_keys & set(keys), "a role key would shadow a map key"


@pytest.mark.parametrize("role", ROLES)
def test_every_action_has_its_method_and_its_permission(role: str) -> None:
    screen = SCREENS[role]
    for action in actions_for(role):
        name = action.action.split("(")[0]
        assert callable(getattr(screen, f"action_{name}", None)), (role, action.action)
        if action.permission:
            assert role in PERMISSIONS[action.permission].roles, (role, action.action)
    assert tuple(screen.ACTIONS) == tuple(actions_for(role))


def test_every_permission_is_reached_by_a_key_of_each_of_its_roles() -> None:
    for name, permission in PERMISSIONS.items():
        for role in permission.roles:
            reached = {a.permission for a in actions_for(role)}
            # the commander's Delete removes a POI or an annotation (whichever list is shown),
            # its Enter on a stored object opens the object editor
            other_key = role == "commander" and name in {
                "remove_poi", "remove_annotation", "update_object",
            }  # fmt: skip
            assert name in reached or other_key, (name, role)


def test_the_footer_labels_are_short_and_shown_only_where_set() -> None:
    for action in ACTIONS:
        assert len(action.footer) <= 9, action  # the footers fit 80 columns
        assert action.key and action.title and action.help


@pytest.mark.parametrize("role", ROLES)
def test_the_session_refuses_what_the_registry_does_not_give_the_role(role: str) -> None:
    session = ConsoleSession(FakeStore(f"{role}-0001", role, role), None, role=role)  # type: ignore[arg-type]
    for name, permission in PERMISSIONS.items():
        if role in permission.roles:
            continue
        with pytest.raises(ActionRefused, match=f"can {permission.what}"):
            session._require(name)
    assert set(session.actions()) == {n for n, p in PERMISSIONS.items() if role in p.roles}


@pytest.mark.parametrize("role", ROLES)
async def test_help_and_palette_list_every_action_of_the_role(role: str) -> None:
    robot = "surveyor" if role == "operator" else None
    session = ConsoleSession(FakeStore(f"{role}-0001", role, role), None, role=role, robot=robot)  # type: ignore[arg-type]
    app = ConsoleApp(session)
    async with app.run_test(size=(100, 30)) as pilot:
        await pilot.pause()
        screen = app.screen
        assert isinstance(screen, SCREENS[role])
        palette = RoleCommands(screen, None)
        titles = [text for text, _, _ in palette._actions()]
        assert titles == [f"{a.title} ({a.key})" for a in actions_for(role)]
        await pilot.press("question_mark")
        help_screen = help_shown(app)
        assert help_screen is not None
        for action in actions_for(role):
            assert (action.key, f"{action.title}: {action.help}") in help_screen.keys
