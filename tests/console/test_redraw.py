"""The widgets redraw only what changed (issue 14, point 2): a table shown again unchanged
does nothing, a changed cell is that cell (`DataTable.update_cell`, a repaint of the table,
never a layout of the screen), rows reordered keep the cursor on the same model; the status
line, the operation indicator and the robot panel repaint themselves without a layout unless
their size may change. And the columns fit the table's width (`fit_widths`).

Each widget runs in a small Textual app (headless); its `refresh` calls are recorded."""

from __future__ import annotations

from dataclasses import replace
from typing import Any

from rich.text import Text
from textual.app import App, ComposeResult
from textual.widget import Widget

from wm_console.services import CommandView, NodeStatus, OperationView, Poi, RobotView
from wm_console.services.models import AckView, Pose, WriterView
from wm_console.widgets.indicator import OperationIndicator
from wm_console.widgets.robot import RobotPanel
from wm_console.widgets.status import StatusLine
from wm_console.widgets.tables import Col, ModelTable, NodeList, PoiList, fit_widths

NODES = [
    NodeStatus("n-self", "commander", "commander", True, last_heard_s=0.0),
    NodeStatus("n-op1", "operator-1", "operator", False, True, "robot stuck", 1.0),
    NodeStatus("n-map", "mapper", "robot", False, last_heard_s=0.0),
]


class Host(App[None]):
    def __init__(self, *widgets: Widget) -> None:
        super().__init__()
        self.widgets = widgets

    def compose(self) -> ComposeResult:
        yield from self.widgets


class Calls:
    """What a widget was asked to redraw: its `refresh` calls (layout or not), and, for a
    table, the cells it updated; for a `Static`, its `update` calls (layout or not)."""

    def __init__(self, widget: Widget) -> None:
        self.layouts = 0
        self.repaints = 0
        self.cells: list[tuple[str, str]] = []
        self.updates: list[bool] = []  # each `update`'s layout flag
        refresh = widget.refresh
        update_cell = getattr(widget, "update_cell", None)
        update = getattr(widget, "update", None)

        def counted_refresh(*regions: Any, layout: bool = False, **kw: Any) -> Any:
            if layout:
                self.layouts += 1
            else:
                self.repaints += 1
            return refresh(*regions, layout=layout, **kw)

        def counted_update_cell(row: Any, column: Any, value: Any, **kw: Any) -> Any:
            self.cells.append((str(row), str(column)))
            assert update_cell is not None
            return update_cell(row, column, value, **kw)

        def counted_update(content: Any = "", *, layout: bool = True) -> Any:
            self.updates.append(layout)
            assert update is not None
            return update(content, layout=layout)

        widget.refresh = counted_refresh  # type: ignore[method-assign]
        if isinstance(widget, ModelTable):
            widget.update_cell = counted_update_cell  # type: ignore[method-assign]
        elif update is not None:
            widget.update = counted_update  # type: ignore[attr-defined]

    @property
    def any(self) -> bool:
        return bool(self.layouts or self.repaints or self.cells or self.updates)


def plain_row(table: ModelTable, index: int) -> list[str]:
    return [str(cell) for cell in table.get_row_at(index)]


async def test_a_table_shown_again_unchanged_redraws_nothing() -> None:
    table = NodeList(id="nodes")
    async with Host(table).run_test(size=(100, 12)) as pilot:
        table.show(NODES)
        await pilot.pause()
        calls = Calls(table)
        table.show([replace(n) for n in NODES])  # equal, not the same objects
        await pilot.pause()
        assert not calls.any, vars(calls)


async def test_a_changed_cell_is_that_cell_and_no_layout() -> None:
    table = NodeList(id="nodes")
    async with Host(table).run_test(size=(100, 12)) as pilot:
        table.show(NODES)
        await pilot.pause()
        calls = Calls(table)
        later = [NODES[0], replace(NODES[1], last_heard_s=7.0), NODES[2]]
        table.show(later)
        await pilot.pause()
        assert calls.cells == [("1", "3")]  # the operator's row (second: its alert), Heard
        assert calls.layouts == 0
        assert plain_row(table, 1)[3] == "7s"
        # A style alone is a change too (`Text` equality ignores it): the mapper gone stale.
        table.show([NODES[0], later[1], replace(NODES[2], stale=True)])
        await pilot.pause()
        assert calls.cells[1:] == [("2", "0"), ("2", "2"), ("2", "3")]  # name, role, heard
        assert str(table.get_row_at(2)[0].style) == "dim"
        assert calls.layouts == 0


async def test_rows_reordered_keep_the_cursor_on_the_same_poi_and_say_it_once() -> None:
    pois = [
        Poi(f"poi-{i}", i, f"p{i}", float(i), 0.0, "active", "n-self", "commander", float(i))
        for i in (1, 2, 3)
    ]
    table = PoiList(id="pois")
    highlighted: list[str] = []

    class Listening(Host):
        def on_model_table_highlighted(self, event: ModelTable.Highlighted) -> None:
            highlighted.append(event.key)

    async with Listening(table).run_test(size=(60, 10)) as pilot:
        table.show(pois)
        await pilot.pause()
        table.select_key("poi-2")
        await pilot.pause()
        assert highlighted == ["poi-1", "poi-2"]
        calls = Calls(table)
        table.show(list(reversed(pois)))  # the robot moved: poi-3 nearest now
        await pilot.pause()
        assert table.keys == ["poi-3", "poi-2", "poi-1"]
        assert table.selected == "poi-2" and table.cursor_row == 1
        assert calls.layouts == 0 and len(calls.cells) > 0
        assert highlighted == ["poi-1", "poi-2"]  # the same POI: not said again
        table.show(pois[:2])  # one POI fewer: the row goes, the cursor stays on poi-2
        await pilot.pause()
        assert table.row_count == 2 and table.selected == "poi-2"


def test_columns_fit_the_room_widest_cut_first_never_below_the_header() -> None:
    columns = [Col("Node", least=6), Col("Heard", fixed=True), Col("Reason")]
    rows = [[Text("operator-1-long"), Text("12s"), Text("stuck at the door, east side")]]
    assert fit_widths(columns, rows, None) == (15, 5, 28)  # natural: cells or headers
    assert fit_widths(columns, rows, 60) == (15, 5, 28)  # fits (with a gutter each)
    # 40 cells: 12 to cut, from the widest (the reason) first
    assert fit_widths(columns, rows, 40) == (15, 5, 17)
    assert fit_widths(columns, rows, 30) == (11, 5, 11)
    # never below the narrowest (header, `least`); fixed columns never cut: too narrow
    assert fit_widths(columns, rows, 10) == (6, 5, 6)


async def test_the_status_line_and_the_indicator_repaint_without_a_layout() -> None:
    status, indicator = StatusLine(id="status"), OperationIndicator(id="operation")
    async with Host(indicator, status).run_test(size=(100, 6)) as pilot:
        await pilot.pause()
        status_calls, indicator_calls = Calls(status), Calls(indicator)
        status.say("position updated to (1.0, 2.0)", "ok")
        status.say("position updated to (1.0, 2.0)", "ok")  # again: nothing
        await pilot.pause()
        assert status_calls.updates == [False] and status_calls.layouts == 0
        assert status.has_class("-ok")
        indicator.show(OperationView())  # as shown already: nothing
        await pilot.pause()
        assert not indicator_calls.any
        indicator.show(OperationView(running=True))  # as wide: a repaint
        await pilot.pause()
        assert indicator_calls.updates == [False] and indicator.has_class("-running")
        you = WriterView("n-self", "commander")
        indicator.show(OperationView(True, command_holder_writer=you, holds_command=True))
        await pilot.pause()  # "command: you", narrower than "command: nobody": a layout
        assert indicator_calls.updates == [False, True]


async def test_the_robot_panel_lays_out_only_when_its_height_may_change() -> None:
    panel = RobotPanel("surveyor", id="robot")
    robot = RobotView("s-1", "surveyor", "surveyor", Pose(1.0, 2.0), mode="navigating")
    async with Host(panel).run_test(size=(60, 12)) as pilot:
        panel.show(robot)
        await pilot.pause()
        calls = Calls(panel)
        panel.show(replace(robot, pose=Pose(1.5, 2.0)))  # it moved: the same lines
        panel.show(replace(robot, pose=Pose(1.5, 2.0)))  # again: nothing
        await pilot.pause()
        assert calls.updates == [False] and calls.layouts == 0
        command = CommandView("c-1", "goto_poi", poi="poi-1")
        refused = AckView("c-1", "refused", reason="no path to the POI")
        panel.show(replace(robot, command=command, ack=refused))  # two more lines
        await pilot.pause()
        assert calls.updates == [False, True]
        assert "no path to the POI" in panel.plain
