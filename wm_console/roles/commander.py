"""`CommanderScreen` (``--role commander``): the map with tabs of POIs, snapshots, stored
objects and annotations beside it, and the nodes.

``a`` Assume Command (needed for the rest), ``o`` / ``x`` Start / Stop Operation, ``p``
designate a POI (pick on the map, then a label), ``n`` annotate the map (`AnnotationActions`),
Delete removes the POI (or, on the annotations tab, the annotation) selected in the list,
``v`` (or Enter on a snapshot, or on its thumbnail on the map) opens a snapshot, ``m`` marks the
selected snapshot as an object of interest (notes, hazard, Store), ``C`` clears all alerts,
``1``/``2``/``3``/``4`` show the POIs, snapshots, stored objects (Enter opens one), annotations.

The POIs proposed on TAK (markers TAK users placed, brought in by a gateway) are listed after
the POIs (``?``, the label and who marked it; ``?`` on the map too, where Enter selects it in
the list): ``y`` accepts the one selected (a POI with its label), ``d`` dismisses it, each over
the proposal as shown (one TAK moved since is refused as changed, and shown anew).

`AnnotationActions` (the analyst's too): ``n`` starts a pick on the map; Enter fixes a first
corner, and the region from it to the cursor is drawn while the cursor moves; Enter again
fixes the opposite corner (on the same cell: that one cell is annotated), and the label and
text dialog opens at once; Esc cancels at either step. The region is the grid cells under the
characters from corner to corner, as drawn. Delete (on the annotations list) removes the
selected annotation as shown (each concurrent version has its row; removing one removes
them all, as they were shown), without a confirmation, like a POI's removal.

Every screen opened here opens at once: what it needs to read first is a lookup in what this
screen shows (the lists), the image is read and decoded once the viewer or editor is shown.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any, ClassVar

from textual.app import ComposeResult
from textual.binding import BindingType
from textual.containers import Horizontal, Vertical
from textual.widgets import TabbedContent, TabPane

from wm_console.rendering.grid import cell_to_char, cell_to_world
from wm_console.rendering.overlay import MarkerKind
from wm_console.roles.base import RoleScreen, role_bindings
from wm_console.screens.annotations import AnnotationDialog, AnnotationInput
from wm_console.screens.objects import ConflictView, ObjectEdit, ObjectEditor
from wm_console.screens.snapshot import SnapshotViewer
from wm_console.services import (
    ActionError,
    AnnotationsChanged,
    Notice,
    ObjectInConflict,
    ObjectsChanged,
    PoisChanged,
    ProposalsChanged,
    SnapshotsChanged,
    StoredObject,
)
from wm_console.services.actions import Action, actions_for
from wm_console.services.models import ProposalView
from wm_console.widgets.mapview import MapView
from wm_console.widgets.prompt import POI_LABEL
from wm_console.widgets.tables import (
    AnnotationList,
    ModelTable,
    NodeList,
    ObjectsTable,
    PoiList,
    SnapshotList,
)
from wmds.core.errors import WmdsError


class ObjectActions:
    """Opening, editing and resolving objects of interest (commander and analyst)."""

    session: Any
    app: Any
    act: Any  # RoleScreen.act
    query_one: Any  # Screen.query_one
    notify: Any  # Screen.notify
    say: Any  # RoleScreen.say
    action_tab: Any  # the role's tab switch: "objects" shows the stored objects

    def action_resolve(self) -> None:
        """The selected object's concurrent versions, in the conflict view."""
        object_id = self.query_one(ObjectsTable).selected
        obj = self.session.object(object_id) if object_id is not None else None
        if obj is None or not obj.conflict:
            self.notify("the selected object has no concurrent versions", timeout=3)
            return
        self.open_conflict(obj)

    def open_object(self, object_id: str) -> None:
        obj = self.session.object(object_id)
        if obj is None:
            self.notify_missing(f"object {object_id} is not held here")
            return
        if obj.conflict:
            self.open_conflict(obj)
            return
        shot = self.session.snapshot(obj.snapshot_id) if obj.snapshot_id else None

        def save(edit: ObjectEdit) -> bool:
            try:
                saved = self.session.update_object(
                    object_id, title=edit.title, notes=edit.notes, hazard=edit.hazard,
                    context=obj.context,  # the object as the editor showed it when it opened
                )  # fmt: skip
            except ObjectInConflict as exc:
                self.app.notify(str(exc), title="Edited elsewhere too", severity="warning")
                if exc.obj is not None:
                    self.app.call_later(self.open_conflict, exc.obj)
                return True
            except (ActionError, WmdsError) as exc:  # shown; the editor stays open
                self.app.notify(str(exc), title="Not saved", severity="error")
                return False
            self.saved_object(saved, f"saved “{edit.title}”")
            return True

        self.app.push_screen(
            ObjectEditor(obj, shot, None, save, load_image=self.jpeg_loader(obj.snapshot_id))
        )

    def jpeg_loader(self, snapshot_id: str) -> Callable[[], bytes | None] | None:
        """Reads a snapshot's JPEG when called (by the screen showing it, once shown)."""
        if not snapshot_id:
            return None
        return lambda: self.session.snapshot_jpeg(snapshot_id)

    def open_conflict(self, obj: StoredObject) -> None:
        def resolve(choose: str | None, merge: Mapping[str, Any] | None) -> bool:
            saved = self.act(
                lambda: self.session.resolve_object(
                    obj.object_id, choose=choose, merge=merge, context=obj.context
                )  # supersedes exactly the versions the view showed
            )
            if saved is None:
                return False
            self.saved_object(saved, f"conflict resolved: {len(obj.versions)} versions made one")
            return True

        self.app.push_screen(ConflictView(obj, resolve))

    def saved_object(self, saved: StoredObject, done: str) -> None:
        """Say a save is done, or, when someone changed the object meanwhile, that both
        versions are kept and how to compare them (the object is selected for ``c``)."""
        if not saved.unseen:
            self.app.notify(done, timeout=3)
            self.say(done, "ok")
            return
        who = ", ".join(dict.fromkeys(v.author_text for v in saved.unseen))
        message = (
            f"saved; {who} changed it meanwhile: {len(saved.versions)} versions, press c to compare"
        )
        self.app.notify(message, title="Edited meanwhile", severity="warning", timeout=10)
        self.say(message, "warning")
        self.show_object(saved.object_id)

    def show_object(self, object_id: str) -> None:
        """Show the stored objects with `object_id` selected, for ``c``."""
        self.action_tab("objects")
        table = self.query_one(ObjectsTable)
        table.show(self.session.objects())
        table.select_key(object_id)

    def notify_missing(self, message: str) -> None:
        self.app.notify(message, severity="warning")


ANNOTATE_PROMPTS: dict[str, str] = {
    "annotate": "Annotate: move the cursor to a corner, Enter",
    "annotate_corner": "Annotate: to the opposite corner, Enter (Enter here: one cell)",
}
ANNOTATING = frozenset(ANNOTATE_PROMPTS)


class AnnotationActions:
    """Annotating the map (commander and analyst): the two-corner pick, the dialog, the list
    and removal (see the module's text)."""

    session: Any
    app: Any
    act: Any  # RoleScreen.act
    query_one: Any  # Screen.query_one
    notify: Any  # Screen.notify
    say: Any  # RoleScreen.say
    picking: str | None
    picks: int
    map_view: Any  # RoleScreen.map_view
    pick_answer: Any  # RoleScreen.pick_answer
    refresh_markers: Any  # RoleScreen.refresh_markers
    action_tab: Any  # the role's tab switch: "annotations" shows the list
    ANNOTATIONS_TAB = "annotations"
    _first_corner: tuple[int, int] | None = None

    def action_annotate(self) -> None:
        if not self.session.allowed("annotate"):
            self.act(lambda: self.session.annotate(0, 0, label="hazard"))  # says why
            return
        self.start_pick("annotate")

    def start_pick(self, purpose: str) -> None:
        if purpose != "annotate_corner":  # a new pick: no corner held
            self.map_view.set_anchor(None)
        super().start_pick(purpose)  # type: ignore[misc]

    def map_point_chosen(self, view: MapView, x: float, y: float, gx: int, gy: int) -> None:
        if self.picking == "annotate":
            self._first_corner = (gx, gy)
            view.set_anchor(view.cursor_block())
            self.start_pick("annotate_corner")
            return
        if self.picking != "annotate_corner":
            super().map_point_chosen(view, x, y, gx, gy)  # type: ignore[misc]
            return
        self.picking = None
        region = view.picking_region()
        view.set_anchor(None)
        if self._first_corner == (gx, gy) or region is None:
            self.open_annotation_dialog(view, (gx, gy, gx, gy))
        else:
            self.open_annotation_dialog(view, region)

    def open_annotation_dialog(self, view: MapView, cells: tuple[int, int, int, int]) -> None:
        x0, y0, x1, y1 = cells
        if (x0, y0) == (x1, y1):
            where = f"cell ({x0}, {y0})"
        else:
            w, h = x1 - x0 + 1, y1 - y0 + 1
            res = view.grid.resolution
            where = f"region {x0}..{x1} x {y0}..{y1} ({w * res:.1f} m x {h * res:.1f} m)"
        self.say(f"Annotate {where}: ↑↓ label, text, Enter", about="dialog")

        def given(answer: AnnotationInput) -> None:
            made = self.act(
                lambda: self.session.annotate(x0, y0, x1, y1, label=answer.label, text=answer.text),
                lambda a: (
                    f"annotated {a.cells_text} as {a.label}" + (f": {a.text}" if a.text else "")
                ),
            )
            if made is not None:
                self.refresh_annotations()
                self.refresh_markers()

        self.app.push_screen(
            AnnotationDialog(where), self.pick_answer("nothing annotated (Esc)", given)
        )

    def action_cancel(self) -> None:
        if self.picking in ANNOTATING:
            self.map_view.set_anchor(None)
        super().action_cancel()  # type: ignore[misc]

    def refresh_annotations(self) -> None:
        self.query_one(AnnotationList).show(self.session.annotations())

    def annotations_shown(self) -> bool:
        """The annotations list is the tab shown."""
        return self.query_one(TabbedContent).active == self.ANNOTATIONS_TAB

    def action_remove_annotation(self) -> None:
        if not self.annotations_shown():
            self.action_tab(self.ANNOTATIONS_TAB)
            self.say("the annotations: select one, Delete removes it")
            return
        shown = self.query_one(AnnotationList).selected_annotation
        if shown is None:
            self.notify("no annotation to remove (n annotates the map)", severity="warning")
            return
        versions = f" (its {shown.versions} versions)" if shown.conflict else ""
        self.act(
            lambda: self.session.remove_annotation(shown.annotation_id, shown.context),
            f"annotation removed: {shown.label} at {shown.cells_text}{versions}",
        )  # the versions shown: one written since stays
        self.refresh_annotations()
        self.refresh_markers()

    def go_to_annotation(self, key: str) -> None:
        """Enter on the list: the map's cursor on the annotation's middle cell."""
        shown = self.query_one(AnnotationList).shown.get(key)
        if shown is None:
            return
        view = self.map_view
        x, y = cell_to_world(view.grid, (shown.x0 + shown.x1) / 2, (shown.y0 + shown.y1) / 2)
        view.move_cursor_to(x, y)


class CommanderScreen(AnnotationActions, ObjectActions, RoleScreen):
    ROLE_TITLE = "Commander"
    ACTIONS: ClassVar[tuple[Action, ...]] = tuple(actions_for("commander"))
    BINDINGS: ClassVar[list[BindingType]] = role_bindings("commander")  # dialogs: see RoleScreen
    PICK_PROMPTS: ClassVar[dict[str, str]] = {**RoleScreen.PICK_PROMPTS, **ANNOTATE_PROMPTS}

    def compose_body(self) -> ComposeResult:
        with Horizontal(id="body"):
            yield MapView(id="map")
            with Vertical(id="side"), TabbedContent(id="tabs", initial="pois"):
                with TabPane("1 POIs", id="pois"):
                    yield PoiList(id="poi-list")
                with TabPane("2 Snaps", id="snapshots"):
                    yield SnapshotList(id="snapshot-list")
                with TabPane("3 Objects", id="objects"):
                    yield ObjectsTable(id="objects-table")
                with TabPane("4 Annot.", id="annotations"):
                    yield AnnotationList(id="annotation-list")
        yield NodeList(id="nodes")  # beneath both: the screen's width

    def on_mount(self) -> None:
        super().on_mount()
        self.map_view.focus()

    def ready_text(self) -> str:
        if self.session.holds_command():
            return "You hold command. o start, x stop, p POI, ? help"
        return "Press a to Assume Command. ? help, ctrl+p every action."

    # -- refreshing --------------------------------------------------------------------------

    def changed(self, notice: Notice) -> None:
        super().changed(notice)
        if isinstance(notice, PoisChanged | ProposalsChanged):
            self.refresh_pois()
        elif isinstance(notice, SnapshotsChanged):
            self.refresh_snapshots()
        elif isinstance(notice, AnnotationsChanged):
            self.refresh_annotations()
        elif isinstance(notice, ObjectsChanged):
            self.refresh_objects()
            self.refresh_snapshots()
            if notice.conflicts:
                self.notify(
                    f"{len(notice.conflicts)} object(s) edited concurrently: 3, then c to resolve",
                    severity="warning",
                )

    def refresh_panels(self) -> None:
        self.refresh_pois()
        self.refresh_snapshots()
        self.refresh_objects()
        self.refresh_annotations()

    def refresh_pois(self) -> None:
        self.query_one(PoiList).show(self.session.pois(), self.session.proposals())

    def refresh_snapshots(self) -> None:
        numbers = {p.poi_id: p.number for p in self.session.pois(include_removed=True)}
        self.query_one(SnapshotList).show(self.session.snapshots(), numbers)

    def refresh_objects(self) -> None:
        self.query_one(ObjectsTable).show(self.session.objects())

    # -- actions -----------------------------------------------------------------------------

    def action_tab(self, tab: str) -> None:
        self.query_one(TabbedContent).active = tab
        table = {
            "pois": PoiList, "snapshots": SnapshotList, "objects": ObjectsTable,
            "annotations": AnnotationList,
        }[tab]  # fmt: skip
        self.focus_now(self.query_one(table))

    def action_assume_command(self) -> None:
        self.act(self.session.assume_command, "you hold command")
        self.refresh_identity()
        self.refresh_indicator()

    def action_release_command(self) -> None:
        self.act(self.session.release_command, "command released")
        self.refresh_identity()
        self.refresh_indicator()

    def action_start_operation(self) -> None:
        self.act(self.session.start_operation, "operation STARTED")
        self.refresh_indicator()

    def action_stop_operation(self) -> None:
        self.act(self.session.stop_operation, "operation STOPPED")
        self.refresh_indicator()

    def action_clear_all_alerts(self) -> None:
        shown = self.query_one(NodeList).shown  # an alert raised since stays raised
        self.act(
            lambda: self.session.clear_all_alerts(shown), lambda c: f"{len(c)} alert(s) cleared"
        )
        self.refresh_nodes()

    def action_designate_poi(self) -> None:
        if not self.session.allowed("designate_poi"):
            self.act(lambda: self.session.designate_poi(0.0, 0.0))  # says why
            return
        self.start_pick("poi")

    def picked(self, purpose: str, x: float, y: float) -> None:
        if purpose != "poi":
            super().picked(purpose, x, y)
            return
        self.say(f"Designate POI at ({x:.1f}, {y:.1f}): type its label, Enter", about="dialog")

        def label_given(label: str) -> None:
            poi = self.act(
                lambda: self.session.designate_poi(x, y, label),
                lambda p: f"POI {p.number} designated at ({p.x:.1f}, {p.y:.1f})",
            )
            if poi is not None:
                self.refresh_pois()
                self.refresh_markers()

        answer = self.pick_answer("no POI designated (Esc)", label_given)
        self.ask(POI_LABEL, answer, f"at ({x:.1f}, {y:.1f})")

    def _selected_proposal(self) -> ProposalView | None:
        """The proposal selected in the POI list (shown if it was not); None, said, if none."""
        table = self.query_one(PoiList)
        if self.query_one(TabbedContent).active != "pois":
            self.action_tab("pois")
        proposal = table.selected_proposal
        if proposal is None:
            why = "select a TAK proposal (?) in the POI list" if table.proposals else ""
            why = why or "no POI proposed on TAK to act on"
            self.notify(why, severity="warning")
            self.say(why, "warning")
        return proposal

    def action_accept_proposal(self) -> None:
        if not self.session.allowed("accept_proposal"):
            self.act(lambda: self.session.accept_proposal(""))  # says why
            return
        shown = self._selected_proposal()
        if shown is None:
            return
        poi = self.act(
            lambda: self.session.accept_proposal(shown.proposal_id, shown.context),
            lambda p: f"TAK proposal accepted: POI {p.number} “{p.label}” ({shown.via_text})",
        )
        self.refresh_pois()
        self.refresh_markers()
        if poi is not None:
            self.query_one(PoiList).select_key(poi.poi_id)

    def action_dismiss_proposal(self) -> None:
        if not self.session.allowed("dismiss_proposal"):
            self.act(lambda: self.session.dismiss_proposal(""))  # says why
            return
        shown = self._selected_proposal()
        if shown is None:
            return
        self.act(
            lambda: self.session.dismiss_proposal(shown.proposal_id, shown.context),
            f"TAK proposal dismissed: “{shown.title}”",
        )
        self.refresh_pois()
        self.refresh_markers()

    def action_remove_selected(self) -> None:
        """Delete: the annotation selected when the annotations are shown, else the POI."""
        if self.annotations_shown():
            self.action_remove_annotation()
        else:
            self.action_remove_poi()

    def action_remove_poi(self) -> None:
        if self.query_one(PoiList).selected_proposal is not None:
            self.notify("a TAK proposal: y accepts it, d dismisses it", severity="warning")
            return
        poi_id = self.query_one(PoiList).selected
        if poi_id is None:
            self.notify("no POI selected (1 shows the list)", severity="warning")
            return
        poi = self.query_one(PoiList).shown.get(poi_id)  # as shown: a later edit is kept
        number = poi.number if poi is not None else "?"
        context = poi.context if poi is not None else None
        self.act(lambda: self.session.remove_poi(poi_id, context), f"POI {number} removed")
        self.refresh_pois()
        self.refresh_markers()

    def _selected_snapshot(self) -> str | None:
        shot = self.query_one(SnapshotList).selected
        if shot is None:
            self.notify("no snapshot yet (2 shows the list)", severity="warning")
        return shot

    def action_open_snapshot(self) -> None:
        shot = self._selected_snapshot()
        if shot is not None:
            self.open_snapshot(shot)

    def action_mark_object(self) -> None:
        shot = self._selected_snapshot()
        if shot is not None:
            self.mark_object(shot)

    def row_chosen(self, table: ModelTable, key: str) -> None:
        if isinstance(table, SnapshotList):
            self.open_snapshot(key)
        elif isinstance(table, ObjectsTable):
            self.open_object(key)
        elif isinstance(table, PoiList):
            poi = table.shown.get(key) or table.selected_proposal
            if poi is not None:
                self.map_view.move_cursor_to(poi.x, poi.y)
        elif isinstance(table, AnnotationList):
            self.go_to_annotation(key)

    def opened_on_map(self, view: MapView, gx: int, gy: int) -> None:
        vp = view.viewport()
        at = cell_to_char(vp, gx, gy)
        if at is None:
            return
        for marker in view.markers_under(*at):
            if marker.kind is MarkerKind.SNAPSHOT:
                self.open_snapshot(marker.key)
                return
            if marker.kind in (MarkerKind.OBJECT, MarkerKind.HAZARD):
                self.open_object(marker.key)
                return
            if marker.kind is MarkerKind.PROPOSAL:
                self.show_proposal(marker.key)
                return

    def show_proposal(self, proposal_id: str) -> None:
        """Enter on a proposal's ``?``: the POI list with it selected, for ``y`` or ``d``."""
        table = self.query_one(PoiList)
        shown = table.proposals.get(proposal_id)
        if shown is None:
            return
        self.query_one(TabbedContent).active = "pois"
        table.select_proposal(proposal_id)
        self.say(f"proposed on TAK ({shown.via_text}): {shown.title}. y accepts, d dismisses")

    def open_snapshot(self, snapshot_id: str) -> None:
        shot = self.session.snapshot(snapshot_id)
        if shot is None:
            self.notify(f"snapshot {snapshot_id} is not held here", severity="warning")
            return
        poi = self.query_one(PoiList).shown.get(shot.poi) if shot.poi else None
        label = f"POI {poi.number} {poi.label}".strip() if poi is not None else ""

        viewer = SnapshotViewer(
            shot, None, poi_label=label, load_image=self.jpeg_loader(snapshot_id),
            on_mark=lambda: self.mark_object(snapshot_id),
        )  # fmt: skip
        self.app.push_screen(viewer)

    def mark_object(self, snapshot_id: str) -> None:
        shot = self.session.snapshot(snapshot_id)
        if shot is None:
            self.notify(f"snapshot {snapshot_id} is not held here", severity="warning")
            return
        existing = self.query_one(ObjectsTable).of_snapshot(snapshot_id)
        if existing is not None:
            self.open_object(existing.object_id)
            return

        def store(edit: ObjectEdit) -> bool:
            stored = self.act(
                lambda: self.session.store_object_from_snapshot(
                    snapshot_id, edit.title, notes=edit.notes, hazard=edit.hazard
                ),
                lambda o: f"stored “{o.title}”" + (" (HAZARD)" if o.hazard else ""),
            )
            if stored is not None:
                self.refresh_objects()
                self.refresh_markers()
            return stored is not None

        self.app.push_screen(
            ObjectEditor(None, shot, None, store, load_image=self.jpeg_loader(snapshot_id))
        )
