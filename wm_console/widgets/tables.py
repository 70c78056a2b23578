"""The console's tables: nodes of the team, POIs, snapshots and stored objects. Each renders
a list of view models and posts a past-tense message naming the row the person chose."""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence

from rich.text import Text
from textual.binding import Binding, BindingType
from textual.message import Message
from textual.widgets import DataTable

from wm_console.services import NodeStatus, Poi, SnapshotView, StoredObject, TrustView

ROLE_SHORT = {"commander": "cmdr", "operator": "oper", "analyst": "anlst", "robot": "robot"}


def clock(ms: int) -> str:
    """``HH:MM:SS`` (UTC) of a writer's wall-clock stamp; ``-`` when unknown."""
    if ms <= 0:
        return "-"
    return time.strftime("%H:%M:%S", time.gmtime(ms / 1000))


def heard(seconds: float | None, is_self: bool) -> str:
    if is_self:
        return "self"
    if seconds is None:
        return "-"
    if seconds < 60:
        return f"{seconds:.0f}s"
    return f"{seconds / 60:.0f}m"


class ModelTable(DataTable[Text | str]):
    """A row-cursor table whose rows are keyed by model ids; keeps the cursor on the same id
    across updates and posts `Chosen` (Enter / click) and `Highlighted`."""

    COLUMNS: tuple[str, ...] = ()
    # DataTable's keys, handled as the app reads them (in order with the role screen's keys)
    BINDINGS: list[BindingType] = [
        Binding(b.key, b.action, b.description, show=False, priority=True)
        for b in DataTable.BINDINGS
        if isinstance(b, Binding)
    ]

    class Chosen(Message):
        def __init__(self, table: ModelTable, key: str) -> None:
            super().__init__()
            self.table = table
            self.key = key

        @property
        def control(self) -> ModelTable:
            return self.table

    class Highlighted(Message):
        def __init__(self, table: ModelTable, key: str) -> None:
            super().__init__()
            self.table = table
            self.key = key

        @property
        def control(self) -> ModelTable:
            return self.table

    def __init__(self, *, id: str | None = None, classes: str | None = None) -> None:
        super().__init__(id=id, classes=classes, cursor_type="row", zebra_stripes=True)
        self.keys: list[str] = []

    def on_mount(self) -> None:
        self.add_columns(*self.COLUMNS)

    @property
    def selected(self) -> str | None:
        """The id of the row under the cursor (None when empty)."""
        if not self.keys or not 0 <= self.cursor_row < len(self.keys):
            return None
        return self.keys[self.cursor_row]

    def set_rows(self, rows: Sequence[tuple[str, Sequence[Text | str]]]) -> None:
        keep = self.selected
        self.clear()
        self.keys = [key for key, _ in rows]
        for key, cells in rows:
            self.add_row(*cells, key=key)
        if keep in self.keys:
            self.move_cursor(row=self.keys.index(keep), animate=False)

    def select_key(self, key: str) -> None:
        if key in self.keys:
            self.move_cursor(row=self.keys.index(key), animate=False)

    def on_data_table_row_selected(self, event: DataTable.RowSelected) -> None:
        event.stop()
        if event.row_key.value is not None:
            self.post_message(self.Chosen(self, str(event.row_key.value)))

    def on_data_table_row_highlighted(self, event: DataTable.RowHighlighted) -> None:
        event.stop()
        if event.row_key is not None and event.row_key.value is not None:
            self.post_message(self.Highlighted(self, str(event.row_key.value)))


class NodeList(ModelTable):
    """Every node of the team: name, alert (the row's name highlighted while active), role,
    last heard, caught up (``yes`` or ``-N`` updates behind), the alert's reason. Its title
    (on its top border) says whose records the node believes (`show_trust`)."""

    COLUMNS = ("Node", "Alert", "Role", "Heard", "Sync", "Reason")
    shown: tuple[NodeStatus, ...] = ()  # as last shown: "clear all" clears these alerts
    trust: TrustView | None = None

    def show_trust(self, trust: TrustView) -> None:
        """Title the list with the trust mode: verified writers, or a warning."""
        self.trust = trust
        style = "green" if trust.verified else "bold black on yellow"
        if trust.insecure:
            style = "bold white on red"
        self.border_title = Text(f" {trust.title} ", style=style)

    def show(self, nodes: Sequence[NodeStatus]) -> None:
        self.shown = tuple(nodes)
        rows = []
        for n in nodes:
            style = "bold white on red" if n.alert_active else ("bold" if n.is_self else "")
            name = Text(n.name + (" *" if n.is_self else ""), style=style)
            alert = (
                Text("ALERT", style="bold white on red")
                if n.alert_active
                else Text("ok", style="green")
            )
            if n.is_self:
                sync = Text("-")
            elif n.caught_up:
                sync = Text("yes", style="green")
            else:
                sync = Text(f"-{n.behind}", style="yellow")
            role = ROLE_SHORT.get(n.role, n.role or "?")
            cells = [name, alert, role, heard(n.last_heard_s, n.is_self), sync, n.alert_reason]
            rows.append((n.node_id, cells))
        self.set_rows(rows)


class PoiList(ModelTable):
    """POIs with their number, label, distance to the robot and map coverage around them."""

    COLUMNS = ("#", "Label", "Dist", "Map")
    shown: Mapping[str, Poi] = {}  # as last shown, by id (replaced, never changed)

    def show(self, pois: Sequence[Poi]) -> None:
        self.shown = {p.poi_id: p for p in pois}
        rows = []
        for p in pois:
            dist = "-" if p.distance is None else f"{p.distance:.1f}m"
            cover = "-" if p.coverage is None else f"{p.coverage:.0%}"
            label = p.label or f"({p.x:.1f}, {p.y:.1f})"
            rows.append((p.poi_id, [Text(str(p.number), style="bold #ffaf00"), label, dist, cover]))
        self.set_rows(rows)


class SnapshotList(ModelTable):
    """Snapshots: when taken (UTC), by which robot, at which POI."""

    COLUMNS = ("Taken", "Robot", "POI")

    def __init__(self, *, id: str | None = None, classes: str | None = None) -> None:
        super().__init__(id=id, classes=classes)
        self.poi_numbers: dict[str, int] = {}

    def show(self, shots: Sequence[SnapshotView], poi_numbers: dict[str, int]) -> None:
        rows = []
        for s in shots:
            number = poi_numbers.get(s.poi)
            poi = f"POI {number}" if number is not None else (s.poi or "-")
            rows.append((s.snapshot_id, [clock(s.taken_ms), s.robot_name, poi]))
        self.set_rows(rows)


class ObjectsTable(ModelTable):
    """The Stored Objects table: title, hazard, notes excerpt, who wrote the version shown
    (`StoredObject.edited_by_text`), when seen."""

    COLUMNS = ("Title", "Hazard", "Notes", "Edited by", "Seen")
    shown: Mapping[str, StoredObject] = {}  # as last shown, by id (replaced, never changed)

    def of_snapshot(self, snapshot_id: str) -> StoredObject | None:
        """The object shown that was stored from snapshot `snapshot_id`, if any."""
        return next((o for o in self.shown.values() if o.snapshot_id == snapshot_id), None)

    def show(self, objects: Sequence[StoredObject]) -> None:
        self.shown = {o.object_id: o for o in objects}
        rows = []
        for o in objects:
            title = Text(o.title)
            if o.conflict:
                title = Text(f"⚠ {o.title} ({len(o.versions)} versions)", style="bold yellow")
            hazard = Text("HAZARD", style="bold white on red") if o.hazard else Text("no")
            rows.append(
                (o.object_id, [title, hazard, o.notes_excerpt, o.edited_by_text, clock(o.seen_ms)])
            )
        self.set_rows(rows)
