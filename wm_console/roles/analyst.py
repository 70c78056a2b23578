"""`AnalystScreen` (``--role analyst``): the Stored Objects table, updating live, with the
nodes; the map in a second tab.

Enter (or ``e``) opens the selected object with its image to edit notes and hazard (Save);
``c`` opens an object's concurrent versions (also offered when a save finds them) to keep one
or merge; ``1`` / ``2`` show the objects / the map.
"""

from __future__ import annotations

from typing import ClassVar

from textual.app import ComposeResult
from textual.binding import Binding, BindingType
from textual.containers import Horizontal, Vertical
from textual.widgets import TabbedContent, TabPane

from wm_console.roles.base import RoleAction, RoleScreen
from wm_console.roles.commander import ObjectActions
from wm_console.services import Notice, ObjectsChanged, SnapshotsChanged
from wm_console.widgets.mapview import MapView
from wm_console.widgets.tables import ModelTable, NodeList, ObjectsTable


class AnalystScreen(ObjectActions, RoleScreen):
    ROLE_TITLE = "Analyst"
    ACTIONS: ClassVar[tuple[RoleAction, ...]] = (
        RoleAction("edit_object", "Open object", "Enter / e", "view and edit the selected object"),
        RoleAction("resolve", "Resolve conflict", "c", "the selected object's versions"),
        RoleAction("tab('objects')", "Stored objects", "1", "show the stored objects"),
        RoleAction("tab('map')", "Map", "2", "show the map"),
    )
    BINDINGS: ClassVar[list[BindingType]] = [
        Binding("e", "edit_object", "Open", priority=True),  # dialogs: see RoleScreen
        Binding("c", "resolve", "Conflict", priority=True),
        Binding("1", "tab('objects')", "Objects", show=False, priority=True),
        Binding("2", "tab('map')", "Map", show=False, priority=True),
    ]

    def compose_body(self) -> ComposeResult:
        with Horizontal(id="body"):
            with TabbedContent(id="tabs", initial="objects"):
                with TabPane("1 Stored objects", id="objects"):
                    yield ObjectsTable(id="objects-table")
                with TabPane("2 Map", id="map-tab"):
                    yield MapView(id="map")
            with Vertical(id="side"):
                yield NodeList(id="nodes")

    def on_mount(self) -> None:
        super().on_mount()
        self.query_one(ObjectsTable).focus()

    def ready_text(self) -> str:
        return "Stored objects: Enter opens one, c resolves a conflict, ? help"

    def changed(self, notice: Notice) -> None:
        super().changed(notice)
        if isinstance(notice, ObjectsChanged | SnapshotsChanged):
            self.refresh_panels()
            if isinstance(notice, ObjectsChanged) and notice.conflicts:
                self.notify(
                    f"{len(notice.conflicts)} object(s) edited concurrently: c to resolve",
                    severity="warning",
                )

    def refresh_panels(self) -> None:
        self.query_one(ObjectsTable).show(self.session.objects())

    def show_map(self) -> None:
        self.query_one(TabbedContent).active = "map-tab"

    def action_tab(self, tab: str) -> None:
        self.query_one(TabbedContent).active = "map-tab" if tab == "map" else "objects"
        if tab == "map":
            self.focus_now(self.map_view)
        else:
            self.focus_now(self.query_one(ObjectsTable))

    def action_edit_object(self) -> None:
        object_id = self.query_one(ObjectsTable).selected
        if object_id is None:
            self.notify("no stored object yet", severity="warning")
            return
        self.open_object(object_id)

    def row_chosen(self, table: ModelTable, key: str) -> None:
        if isinstance(table, ObjectsTable):
            self.open_object(key)


__all__ = ["AnalystScreen", "MapView"]
