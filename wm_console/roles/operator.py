"""`OperatorScreen` (``--role operator --robot NAME``): the map, the operator's robot (status,
acks, teleop velocity), the POIs sorted by distance to it (with map coverage), the nodes.

Teleoperation: ``w``/``s`` (or ctrl+up/down) change the forward speed, ``a``/``d`` (or
ctrl+left/right) the turn rate; the velocity is sent every `TELEOP_PERIOD_S` while it is not
zero (the robot stops by itself when commands stop coming); space stops the robot at once.
``g`` (or Enter on the POI list) sends the robot to the POI under the list cursor, ``n``
commands a snapshot, ``e`` sends it exploring (the mapper explores on its own until driven or
stopped; once stopped it stays stopped until ``e`` again), ``i`` enters the robot's initial
pose on the map.

What a command did is what the robot's ack says: the status line and the robot panel say
"sent, waiting for the robot" until the ack for that command arrives, then accepted, in
progress, done, failed or refused (with the robot's reason, in red); never "going" before.
"""

from __future__ import annotations

import math
from typing import ClassVar

from textual.app import ComposeResult
from textual.binding import BindingType
from textual.containers import Horizontal, Vertical
from textual.timer import Timer

from wm_console.roles.base import RoleScreen, role_bindings
from wm_console.services import (
    CommandView,
    ConsoleSession,
    Notice,
    PoisChanged,
    PositionsChanged,
    RobotView,
)
from wm_console.services.actions import Action, actions_for
from wm_console.widgets.mapview import MapView
from wm_console.widgets.prompt import HEADING
from wm_console.widgets.robot import RobotPanel, ack_sentence, command_title
from wm_console.widgets.tables import ModelTable, NodeList, PoiList

TELEOP_PERIOD_S = 0.2
LINEAR_STEP = 0.1  # m/s per key press
ANGULAR_STEP = 0.3  # rad/s per key press
LINEAR_MAX = 0.6
ANGULAR_MAX = 1.5


class OperatorScreen(RoleScreen):
    ROLE_TITLE = "Operator"
    ACTIONS: ClassVar[tuple[Action, ...]] = tuple(actions_for("operator"))
    BINDINGS: ClassVar[list[BindingType]] = role_bindings("operator")

    def __init__(self, session: ConsoleSession) -> None:
        super().__init__(session)
        self.linear = 0.0
        self.angular = 0.0
        self._teleop: Timer | None = None
        self.awaiting: str | None = None  # the id of the command sent, until its final ack
        self.awaited_state = ""  # the state of its ack said last

    def compose_body(self) -> ComposeResult:
        with Horizontal(id="body"):
            yield MapView(id="map")
            with Vertical(id="side"):
                yield RobotPanel(self.session.robot or "no robot", id="robot")
                yield PoiList(id="pois")
        yield NodeList(id="nodes")  # beneath both: the screen's width

    def on_mount(self) -> None:
        super().on_mount()
        self._teleop = self.set_interval(TELEOP_PERIOD_S, self._send_velocity, pause=True)
        self.map_view.focus()

    def ready_text(self) -> str:
        robot = self.session.robot_label or "no robot (start with --robot NAME)"
        return f"Operating {robot}. w/a/s/d drive, space stop, g go to POI, e explore, ? help"

    # -- refreshing --------------------------------------------------------------------------

    def changed(self, notice: Notice) -> None:
        super().changed(notice)
        if isinstance(notice, PoisChanged):
            self.refresh_panels()

    def refresh_panels(self) -> None:
        self.query_one(PoiList).show(self.session.pois())

    def poi_numbers(self) -> dict[str, int]:
        return {p.poi_id: p.number for p in self.query_one(PoiList).shown.values()}

    def refresh_robots(self) -> None:
        view = self.session.robot_view()
        panel = self.query_one(RobotPanel)
        panel.show(view, self.poi_numbers())
        panel.show_velocity(self.linear, self.angular, self.driving)
        self.acked(view)
        if self.saying() == "ready" and view is not None:  # the robot's name has arrived
            self.say(self.ready_text(), about="ready")

    def sent(self, command: CommandView | None) -> None:
        """A command just written: say it waits for the robot (never that it is done)."""
        if command is None:
            return
        self.awaiting, self.awaited_state = command.command_id, ""
        robot = self.session.robot_label or "the robot"
        title = command_title(command, self.poi_numbers())
        self.say(f"{title}: sent, waiting for {robot}", about="command")
        self.refresh_robots()

    def acked(self, view: RobotView | None) -> None:
        """Say the robot's answer to the command this console sent, once per new state."""
        if self.awaiting is None or view is None:
            return
        if view.command is None or view.command.command_id != self.awaiting:
            self.awaiting = None  # replaced by a newer command (from another console)
            return
        ack = view.ack
        if not view.acked or ack is None or ack.state == self.awaited_state:
            return
        self.awaited_state = ack.state
        sentence = ack_sentence(view, self.poi_numbers()) or ""
        if ack.state in ("refused", "failed"):
            self.notify(sentence, title=f"Robot {ack.state}", severity="error", timeout=6)
            self.say(sentence, "error", about="command")
        else:
            self.say(sentence, "ok", about="command")
        if ack.state in ("refused", "failed", "done"):
            self.awaiting = None

    def redraw(self) -> None:
        dirty = set(self._dirty)
        super().redraw()
        if PositionsChanged in dirty:
            self.refresh_panels()  # distances to the robot

    # -- teleop ------------------------------------------------------------------------------

    @property
    def driving(self) -> bool:
        return self.linear != 0.0 or self.angular != 0.0

    def action_drive(self, direction: str) -> None:
        if direction == "forward":
            self.linear = min(LINEAR_MAX, self.linear + LINEAR_STEP)
        elif direction == "back":
            self.linear = max(-LINEAR_MAX, self.linear - LINEAR_STEP)
        elif direction == "left":
            self.angular = min(ANGULAR_MAX, self.angular + ANGULAR_STEP)
        elif direction == "right":
            self.angular = max(-ANGULAR_MAX, self.angular - ANGULAR_STEP)
        self.linear = round(self.linear, 3)
        self.angular = round(self.angular, 3)
        if not self._send_velocity():
            return
        if self._teleop is not None:
            if self.driving:
                self._teleop.resume()
            else:
                self._teleop.pause()
        self.say(f"teleop: {self.linear:+.1f} m/s, {self.angular:+.1f} rad/s (space stops)", "ok")

    def _send_velocity(self) -> bool:
        """Send the current velocity; on a refusal stop sending (and say why once)."""
        linear, angular = self.linear, self.angular
        sent = self.act(lambda: self.session.teleop(None, linear, angular) or True)
        if sent is None:
            self.linear = self.angular = 0.0
            if self._teleop is not None:
                self._teleop.pause()
        self.query_one(RobotPanel).show_velocity(self.linear, self.angular, self.driving)
        return sent is not None

    def action_stop_robot(self) -> None:
        self.linear = self.angular = 0.0
        if self._teleop is not None:
            self._teleop.pause()
        self.query_one(RobotPanel).show_velocity(0.0, 0.0, False)
        self.sent(self.act(lambda: self.session.stop_robot()))

    # -- commands ----------------------------------------------------------------------------

    def action_goto_poi(self) -> None:
        poi_id = self.query_one(PoiList).selected
        if poi_id is None:
            self.notify("no POI to go to yet (the commander designates them)", severity="warning")
            return
        self._goto(poi_id)

    def row_chosen(self, table: ModelTable, key: str) -> None:
        if isinstance(table, PoiList):
            self._goto(key)

    def on_model_table_highlighted(self, event: PoiList.Highlighted) -> None:
        if isinstance(event.table, PoiList):
            poi = self.session.poi(event.key)
            if poi is not None:
                self.map_view.move_cursor_to(poi.x, poi.y)

    def _goto(self, poi_id: str) -> None:
        self.sent(self.act(lambda: self.session.goto_poi(None, poi_id)))

    def action_snapshot(self) -> None:
        self.sent(self.act(lambda: self.session.take_snapshot()))

    def action_explore(self) -> None:
        self.sent(self.act(lambda: self.session.explore()))

    def action_initial_pose(self) -> None:
        self.start_pick("initial_pose")

    def picked(self, purpose: str, x: float, y: float) -> None:
        if purpose != "initial_pose":
            super().picked(purpose, x, y)
            return
        robot = self.query_one(RobotPanel).robot  # as shown: no store read before the dialog
        heading = robot.pose.heading if robot is not None and robot.pose is not None else 0.0
        default = str(round(math.degrees(heading)) % 360)
        self.say(f"Initial pose at ({x:.1f}, {y:.1f}): type the heading, Enter", about="dialog")

        def heading_given(text: str) -> None:
            try:
                degrees = float(text or "0")
            except ValueError:
                self.notify(f"{text!r} is not a number of degrees", severity="error")
                return
            rad = math.radians(degrees)
            self.sent(self.act(lambda: self.session.set_initial_pose(None, x, y, rad)))

        answer = self.pick_answer("no initial pose sent (Esc)", heading_given)
        self.ask(HEADING, answer, f"at ({x:.1f}, {y:.1f})", default)
