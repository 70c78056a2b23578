"""One screen per role: `OperatorScreen`, `CommanderScreen`, `AnalystScreen` (`RoleScreen`)."""

from __future__ import annotations

from wm_console.roles.analyst import AnalystScreen
from wm_console.roles.base import RoleScreen
from wm_console.roles.commander import CommanderScreen
from wm_console.roles.operator import OperatorScreen

SCREENS: dict[str, type[RoleScreen]] = {
    "commander": CommanderScreen,
    "operator": OperatorScreen,
    "analyst": AnalystScreen,
}

__all__ = ["SCREENS", "AnalystScreen", "CommanderScreen", "OperatorScreen", "RoleScreen"]
