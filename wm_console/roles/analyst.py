"""`AnalystScreen` (``--role analyst``): the Stored Objects table, updating live, with the
nodes; the map in a second tab, the annotations of the map in a third.

Enter (or ``e``) opens the selected object with its image to edit notes and hazard (Save);
``c`` opens an object's concurrent versions (also offered when a save finds them) to keep one
or merge; ``n`` annotates the map (a corner, Enter, the opposite corner, Enter, then the
label and text: `wm_console.roles.commander.AnnotationActions`), Delete removes the
annotation selected in the list; ``1`` / ``2`` / ``3`` show the objects / the map / the
annotations (Enter on one shows it on the map).
"""

from __future__ import annotations

from typing import ClassVar

from textual.app import ComposeResult
from textual.binding import BindingType
from textual.containers import Horizontal, Vertical
from textual.widgets import TabbedContent, TabPane

from wm_console.roles.base import RoleScreen, role_bindings
from wm_console.roles.commander import ANNOTATE_PROMPTS, AnnotationActions, ObjectActions
from wm_console.services import AnnotationsChanged, Notice, ObjectsChanged, SnapshotsChanged
from wm_console.services.actions import Action, actions_for
from wm_console.widgets.mapview import MapView
from wm_console.widgets.tables import AnnotationList, ModelTable, NodeList, ObjectsTable


class AnalystScreen(AnnotationActions, ObjectActions, RoleScreen):
    ROLE_TITLE = "Analyst"
    ACTIONS: ClassVar[tuple[Action, ...]] = tuple(actions_for("analyst"))
    BINDINGS: ClassVar[list[BindingType]] = role_bindings("analyst")  # dialogs: see RoleScreen
    PICK_PROMPTS: ClassVar[dict[str, str]] = {**RoleScreen.PICK_PROMPTS, **ANNOTATE_PROMPTS}
    TABS: ClassVar[dict[str, str]] = {
        "objects": "objects", "map": "map-tab", "annotations": "annotations",
    }  # fmt: skip

    def compose_body(self) -> ComposeResult:
        with Horizontal(id="body"):
            with TabbedContent(id="tabs", initial="objects"):
                with TabPane("1 Stored objects", id="objects"):
                    yield ObjectsTable(id="objects-table")
                with TabPane("2 Map", id="map-tab"):
                    yield MapView(id="map")
                with TabPane("3 Annotations", id="annotations"):
                    yield AnnotationList(id="annotation-list")
            with Vertical(id="side"):
                yield NodeList(id="nodes")

    def on_mount(self) -> None:
        super().on_mount()
        self.query_one(ObjectsTable).focus()

    def ready_text(self) -> str:
        return "Stored objects: Enter opens one, c resolves a conflict, ? help"

    def changed(self, notice: Notice) -> None:
        super().changed(notice)
        if isinstance(notice, AnnotationsChanged):
            self.refresh_annotations()
        if isinstance(notice, ObjectsChanged | SnapshotsChanged):
            self.query_one(ObjectsTable).show(self.session.objects())
            if isinstance(notice, ObjectsChanged) and notice.conflicts:
                self.notify(
                    f"{len(notice.conflicts)} object(s) edited concurrently: c to resolve",
                    severity="warning",
                )

    def refresh_panels(self) -> None:
        self.query_one(ObjectsTable).show(self.session.objects())
        self.refresh_annotations()

    def show_map(self) -> None:
        self.query_one(TabbedContent).active = "map-tab"

    def action_tab(self, tab: str) -> None:
        self.query_one(TabbedContent).active = self.TABS[tab]
        if tab == "map":
            self.focus_now(self.map_view)
        elif tab == "annotations":
            self.focus_now(self.query_one(AnnotationList))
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
        elif isinstance(table, AnnotationList):
            self.action_tab("map")
            self.go_to_annotation(key)


__all__ = ["AnalystScreen", "MapView"]
