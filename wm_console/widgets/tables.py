"""The console's tables: nodes of the team (TAK users marked as from TAK, via their
gateway), POIs (and, for the commander, the POIs proposed on TAK), snapshots, stored objects
and annotations. Each renders a list of view models and posts a past-tense message naming the
row the person chose."""

from __future__ import annotations

import time
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass

from rich.cells import cell_len
from rich.console import Console, ConsoleOptions
from rich.segment import Segment
from rich.text import Text
from textual.binding import Binding, BindingType
from textual.message import Message
from textual.widgets import DataTable

from wm_console.services import (
    NodeStatus,
    Poi,
    ProposalView,
    SnapshotView,
    StoredObject,
    TrustView,
)
from wm_console.services.models import AnnotationView

ROLE_SHORT = {
    "commander": "cmdr", "operator": "oper", "analyst": "anlst", "robot": "robot",
    "gateway": "gatew", "tak": "TAK",
}  # fmt: skip
PROPOSAL_MARK = "?"  # a proposal's "#" in the POI list: its glyph on the map
PROPOSAL_KEY = "proposal "  # + its id: a proposal's row key (a POI id has no space)
GUTTER = 1  # cells between two columns
CellKeys = tuple[tuple[object, ...], ...]  # `cell_key` of each cell of a row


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


@dataclass(frozen=True, slots=True)
class Col:
    """A column of a `ModelTable`: its header and whether its cells may be cut (with an
    ellipsis, never narrower than the header or `least`) when the table is too narrow."""

    label: str
    fixed: bool = False  # times, counts, states: shown whole or not at all
    least: int = 0  # a cut column keeps at least this many cells
    wide: int = 0  # at least this wide (a value growing by a digit leaves the columns be)

    def narrowest(self, natural: int) -> int:
        if self.fixed:
            return natural
        return min(natural, max(cell_len(self.label), self.least))


class Cell(Text):
    """A table cell: drawn one cell narrower than its column (`GUTTER`), so that a cut
    cell's ellipsis still leaves a gap before the next column."""

    def __rich_console__(self, console: Console, options: ConsoleOptions) -> Iterable[Segment]:
        return super().__rich_console__(console, options.update_width(options.max_width - GUTTER))


def as_cell(value: Text | str) -> Cell:
    """A cell as shown: one line, cut with an ellipsis (a str is plain text, never markup)."""
    if isinstance(value, Text):
        cell = Cell(value.plain, style=value.style, no_wrap=True, overflow="ellipsis", end="")
        cell.spans = value.spans
        return cell
    return Cell(value, no_wrap=True, overflow="ellipsis", end="")


def cell_key(text: Text) -> tuple[object, ...]:
    """What a cell shows: its text and styles (`Text.__eq__` ignores the base style)."""
    return (text.plain, str(text.style), tuple((s.start, s.end, str(s.style)) for s in text.spans))


def fit_widths(
    columns: Sequence[Col], rows: Sequence[Sequence[Text]], room: int | None
) -> tuple[int, ...]:
    """Each column's width: as wide as its widest cell and header; when they do not fit in
    `room` cells (gutters included), the widest column that may be cut is cut first, one cell
    at a time, down to its narrowest."""
    widths = [
        max(
            cell_len(col.label), col.wide, *(cell_len(row[i].plain) for row in rows if i < len(row))
        )
        for i, col in enumerate(columns)
    ]
    if room is None:
        return tuple(widths)
    least = [col.narrowest(w) for col, w in zip(columns, widths, strict=True)]
    excess = sum(widths) + GUTTER * len(widths) - room
    while excess > 0:
        cuttable = [i for i, w in enumerate(widths) if w > least[i]]
        if not cuttable:
            break  # wider than the table at the narrowest: it scrolls sideways
        widest = max(cuttable, key=lambda i: widths[i])
        widths[widest] -= 1
        excess -= 1
    return tuple(widths)


class ModelTable(DataTable[Text]):
    """A row-cursor table of view models; keeps the cursor on the same model id across
    updates and posts `Chosen` (Enter / click) and `Highlighted` (once per id highlighted).

    Updates redraw only what changed: rows are positions (``"0"``, ``"1"``...), so a new value
    in a cell is `update_cell` (a repaint of the table, no layout of the screen); rows are
    added or removed only at the end when their number changes; the columns are set anew
    only when their widths change (`fit_widths`: the columns fit the table's width, a resize
    fits them again). Cells are `Cell`s (a str is shown as plain text, never as markup)."""

    COLUMNS: tuple[Col | str, ...] = ()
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
        # no padding in the cells: one cell of gutter after each column (`GUTTER`) instead
        super().__init__(
            id=id, classes=classes, cursor_type="row", zebra_stripes=True, cell_padding=0
        )
        self.keys: list[str] = []  # the model id of each row, in order
        self.cells: list[tuple[Cell, ...]] = []  # each row's cells as shown
        self._shown: list[CellKeys] = []  # `cell_key` of each cell, by row
        self._widths: tuple[int, ...] | None = None  # the columns' widths, once set
        self._highlighted: str | None = None  # the id `Highlighted` was posted for last

    @classmethod
    def columns_spec(cls) -> tuple[Col, ...]:
        return tuple(c if isinstance(c, Col) else Col(c) for c in cls.COLUMNS)

    @classmethod
    def headers(cls) -> tuple[str, ...]:
        """The column headers, in order."""
        return tuple(col.label for col in cls.columns_spec())

    def on_mount(self) -> None:
        self._show(self.keys, self.cells)

    def on_resize(self) -> None:
        self._show(self.keys, self.cells)

    @property
    def selected(self) -> str | None:
        """The id of the row under the cursor (None when empty)."""
        if not self.keys or not 0 <= self.cursor_row < len(self.keys):
            return None
        return self.keys[self.cursor_row]

    def set_rows(self, rows: Sequence[tuple[str, Sequence[Text | str]]]) -> None:
        """Show `rows` (model id, cells), changing only what differs from what is shown."""
        keys = [key for key, _ in rows]
        cells = [tuple(as_cell(cell) for cell in row) for _, row in rows]
        self._show(keys, cells)

    def select_key(self, key: str) -> None:
        if key in self.keys:
            self.move_cursor(row=self.keys.index(key), animate=False)

    def _room(self, rows: int) -> int | None:
        """The cells of width the columns have (None until the table is laid out)."""
        width, height = self.content_size
        if width <= 0:
            return None
        if rows + (1 if self.show_header else 0) > height:
            width -= self.styles.scrollbar_size_vertical
        return width

    def _show(self, keys: list[str], cells: list[tuple[Cell, ...]]) -> None:
        keep = self.selected
        self.keys, self.cells = keys, cells
        if self._highlighted not in keys:
            self._highlighted = None  # gone: said again when highlighted again
        if not self.is_mounted:
            return  # shown once mounted
        widths = fit_widths(self.columns_spec(), cells, self._room(len(cells)))
        shown = [tuple(cell_key(c) for c in row) for row in cells]
        if widths != self._widths:
            self._rebuild(widths, cells)
        else:
            self._update(shown, cells)
        self._shown = shown
        if keep is not None and keep in keys and keys.index(keep) != self.cursor_row:
            self.move_cursor(row=keys.index(keep), animate=False)

    def _rebuild(self, widths: tuple[int, ...], cells: list[tuple[Cell, ...]]) -> None:
        self._widths = widths
        self.clear(columns=True)
        for i, (col, width) in enumerate(zip(self.columns_spec(), widths, strict=True)):
            self.add_column(Cell(col.label), width=width + GUTTER, key=str(i))
        for index, row in enumerate(cells):
            self.add_row(*row, key=str(index))

    def _update(self, shown: list[CellKeys], cells: list[tuple[Cell, ...]]) -> None:
        before = self._shown
        for index, (now, row) in enumerate(zip(shown, cells, strict=True)):
            if index >= len(before):
                self.add_row(*row, key=str(index))
                continue
            for column, (key, cell) in enumerate(zip(now, row, strict=True)):
                if column < len(before[index]) and before[index][column] == key:
                    continue
                self.update_cell(str(index), str(column), cell)
        for index in range(len(before) - 1, len(shown) - 1, -1):
            self.remove_row(str(index))

    def on_data_table_row_selected(self, event: DataTable.RowSelected) -> None:
        event.stop()
        key = self.selected
        if key is not None:
            self.post_message(self.Chosen(self, key))

    def on_data_table_row_highlighted(self, event: DataTable.RowHighlighted) -> None:
        event.stop()
        key = self.selected  # the row under the cursor now (the rows may have changed since)
        if key is not None and key != self._highlighted:
            self._highlighted = key
            self.post_message(self.Highlighted(self, key))


class NodeList(ModelTable):
    """Every node of the team: name (a TAK user's followed by "TAK via <gateway>"), alert
    (the row's name highlighted while active), role, last heard (dim once stale, ``lost``
    past the peer timeout), caught up (``yes`` or ``-N`` updates behind), the alert's reason.
    Its title (on its top border) says whose records the node believes (`show_trust`)."""

    COLUMNS = (
        Col("Node", least=8),
        Col("Alert", fixed=True),
        Col("Role", fixed=True),
        Col("Heard", fixed=True),
        Col("Sync", fixed=True, wide=4),
        Col("Reason", least=8),
    )
    shown: tuple[NodeStatus, ...] = ()  # as last shown: "clear all" clears these alerts
    trust: TrustView | None = None

    def show_trust(self, trust: TrustView) -> None:
        """Title the list with the trust mode: verified writers, or a warning."""
        if trust == self.trust:
            return
        self.trust = trust
        style = "green" if trust.verified else "bold black on yellow"
        if trust.insecure:
            style = "bold white on red"
        self.border_title = Text(f" {trust.title} ", style=style)

    def show(self, nodes: Sequence[NodeStatus]) -> None:
        """Show `nodes` in their order, but this node first and then the nodes whose alert
        is active: a raised alert is never scrolled out of sight."""
        self.shown = tuple(nodes)
        ordered = sorted(nodes, key=lambda n: (not n.is_self, not n.alert_active))
        self.set_rows([(n.node_id, node_cells(n)) for n in ordered])


def node_cells(n: NodeStatus) -> list[Text | str]:
    """A node's row of the `NodeList`."""
    faded = "dim" if n.stale or n.lost else ""
    style = "bold white on red" if n.alert_active else ("bold" if n.is_self else faded)
    name = Text(n.name + (" *" if n.is_self else ""), style=style)
    if n.is_tak:
        name.append(f" · {n.via_text}", style="italic #5fafff" if not n.alert_active else style)
    alert = (
        Text("ALERT", style="bold white on red") if n.alert_active else Text("ok", style="green")
    )
    if n.is_self or n.is_tak:  # (a TAK user has no store to be in sync)
        sync = Text("-")
    elif n.caught_up:
        sync = Text("yes", style="green")
    else:
        sync = Text(f"-{n.behind}", style="yellow")
    role = Text(ROLE_SHORT.get(n.role, n.role or "?"), style=faded)
    if n.lost:
        seen = Text("lost", style="bold red")
    else:
        seen = Text(heard(n.last_heard_s, n.is_self), style=faded)
    reason = Text(n.alert_reason, style="bold red" if n.alert_active else "")
    return [name, alert, role, seen, sync, reason]


class PoiList(ModelTable):
    """POIs with their number, label, distance to the robot and map coverage around them;
    then, when given, the POIs proposed on TAK (``?`` and the label with who marked it),
    to accept or dismiss (`selected_proposal`)."""

    COLUMNS = (
        Col("#", fixed=True, wide=2),
        Col("Label", least=6),
        Col("Dist", fixed=True, wide=6),
        Col("Map", fixed=True, wide=4),
    )
    shown: Mapping[str, Poi] = {}  # as last shown, by id (replaced, never changed)
    proposals: Mapping[str, ProposalView] = {}  # as last shown, by id

    def show(self, pois: Sequence[Poi], proposals: Sequence[ProposalView] = ()) -> None:
        self.shown = {p.poi_id: p for p in pois}
        self.proposals = {p.proposal_id: p for p in proposals}
        rows: list[tuple[str, Sequence[Text | str]]] = []
        for p in pois:
            dist = "-" if p.distance is None else f"{p.distance:.1f}m"
            cover = "-" if p.coverage is None else f"{p.coverage:.0%}"
            label = p.label or f"({p.x:.1f}, {p.y:.1f})"
            rows.append((p.poi_id, [Text(str(p.number), style="bold #ffaf00"), label, dist, cover]))
        for q in proposals:
            mark = Text(PROPOSAL_MARK, style="bold #ffaf00 on #3a3a3a")
            title = Text(q.title, style="italic")
            title.append(" TAK", style="bold #5fafff")
            rows.append((PROPOSAL_KEY + q.proposal_id, [mark, title, "-", "-"]))
        self.set_rows(rows)

    @property
    def selected_proposal(self) -> ProposalView | None:
        """The proposal under the cursor (None on a POI's row, or when none is)."""
        key = self.selected
        if key is None or not key.startswith(PROPOSAL_KEY):
            return None
        return self.proposals.get(key[len(PROPOSAL_KEY) :])

    def select_proposal(self, proposal_id: str) -> None:
        self.select_key(PROPOSAL_KEY + proposal_id)


class SnapshotList(ModelTable):
    """Snapshots: when taken (UTC), by which robot, at which POI."""

    COLUMNS = (Col("Taken", fixed=True), Col("Robot", least=6), Col("POI", least=6))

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

    COLUMNS = (
        Col("Title", least=6),
        Col("Hazard", fixed=True),
        Col("Notes", least=5),
        Col("Edited by"),
        Col("Seen", fixed=True),
    )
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


LABEL_STYLES = {"hazard": "bold white on #870000", "blocked": "bold white on #4e4e4e",
                "text": "bold black on #d7d75f"}  # fmt: skip


class AnnotationList(ModelTable):
    """Annotations of the map, one row per version (concurrent versions of one annotation
    each have a row, marked ⚠): label, text, cells, who wrote the version
    (`AnnotationView.author_text`). Rows are keyed ``<id> <dot>``; `shown` maps them."""

    COLUMNS = (Col("Label", least=6), Col("Text", least=4), Col("Cells", least=5), Col("By"))
    shown: Mapping[str, AnnotationView] = {}  # as last shown, by row key

    def show(self, annotations: Sequence[AnnotationView]) -> None:
        self.shown = {f"{a.annotation_id} {a.dot}": a for a in annotations}
        rows = []
        for key, a in self.shown.items():
            label = Text(f" {a.label} ", style=LABEL_STYLES.get(a.label, "bold"))
            if a.conflict:
                label = Text(f"⚠ {a.label} ({a.versions} versions)", style="bold yellow")
            rows.append((key, [label, a.text, a.cells_text, a.author_text]))
        self.set_rows(rows)

    @property
    def selected_annotation(self) -> AnnotationView | None:
        key = self.selected
        return self.shown.get(key) if key is not None else None
