"""`OperatorScreen` (``--role operator --robot NAME``): the map, the operator's robot (status,
acks, teleop velocity), the POIs sorted by distance to it (with map coverage), the nodes.

Teleoperation: ``w``/``s`` (or ctrl+up/down) change the forward speed, ``a``/``d`` (or
ctrl+left/right) the turn rate; the velocity is sent every `TELEOP_PERIOD_S` while it is not
zero (the robot stops by itself when commands stop coming); space stops the robot at once.
``g`` (or Enter on the POI list) sends the robot to the POI under the list cursor, ``n``
commands a snapshot, ``i`` enters the robot's initial pose on the map.
"""

from __future__ import annotations

import math
from typing import ClassVar

from textual.app import ComposeResult
from textual.binding import Binding, BindingType
from textual.containers import Horizontal, Vertical
from textual.timer import Timer

from wm_console.roles.base import RoleAction, RoleScreen
from wm_console.screens.prompts import HeadingDialog
from wm_console.services import ConsoleSession, Notice, PoisChanged, PositionsChanged
from wm_console.widgets.mapview import MapView
from wm_console.widgets.robot import RobotPanel
from wm_console.widgets.tables import NodeList, PoiList

TELEOP_PERIOD_S = 0.2
LINEAR_STEP = 0.1  # m/s per key press
ANGULAR_STEP = 0.3  # rad/s per key press
LINEAR_MAX = 0.6
ANGULAR_MAX = 1.5


class OperatorScreen(RoleScreen):
    ROLE_TITLE = "Operator"
    ACTIONS: ClassVar[tuple[RoleAction, ...]] = (
        RoleAction("goto_poi", "Go to POI", "g", "send the robot to the POI selected in the list"),
        RoleAction("snapshot", "Take snapshot", "n", "command the robot to take a snapshot"),
        RoleAction("initial_pose", "Initial pose", "i", "enter the robot's pose on the map"),
        RoleAction("drive('forward')", "Teleop: faster", "w / ctrl+up", "more forward speed"),
        RoleAction("drive('back')", "Teleop: slower", "s / ctrl+down", "less speed, then back"),
        RoleAction("drive('left')", "Teleop: turn left", "a / ctrl+left", "turn left more"),
        RoleAction("drive('right')", "Teleop: turn right", "d / ctrl+right", "turn right more"),
        RoleAction("stop_robot", "Stop robot", "space", "zero velocity and a stop command"),
    )
    BINDINGS: ClassVar[list[BindingType]] = [
        Binding("w,ctrl+up", "drive('forward')", "Fwd", show=False),
        Binding("s,ctrl+down", "drive('back')", "Back", show=False),
        Binding("a,ctrl+left", "drive('left')", "Left", show=False),
        Binding("d,ctrl+right", "drive('right')", "Right", show=False),
        Binding("space", "stop_robot", "Stop", priority=True),
        Binding("g", "goto_poi", "Go POI"),
        Binding("n", "snapshot", "Snapshot"),
        Binding("i", "initial_pose", "Init pose"),
    ]

    def __init__(self, session: ConsoleSession) -> None:
        super().__init__(session)
        self.linear = 0.0
        self.angular = 0.0
        self._teleop: Timer | None = None

    def compose_body(self) -> ComposeResult:
        with Horizontal(id="body"):
            yield MapView(id="map")
            with Vertical(id="side"):
                yield RobotPanel(self.session.robot or "no robot", id="robot")
                yield PoiList(id="pois")
                yield NodeList(id="nodes")

    def on_mount(self) -> None:
        super().on_mount()
        self._teleop = self.set_interval(TELEOP_PERIOD_S, self._send_velocity, pause=True)
        self.map_view.focus()

    def ready_text(self) -> str:
        robot = self.session.robot_label or "no robot (start with --robot NAME)"
        return f"Operating {robot}. w/a/s/d drive, space stop, g go to POI, n snapshot, ? help"

    # -- refreshing --------------------------------------------------------------------------

    def changed(self, notice: Notice) -> None:
        super().changed(notice)
        if isinstance(notice, PoisChanged):
            self.refresh_panels()

    def refresh_panels(self) -> None:
        self.query_one(PoiList).show(self.session.pois())

    def refresh_robots(self) -> None:
        self.query_one(RobotPanel).show(self.session.robot_view())
        self.query_one(RobotPanel).show_velocity(self.linear, self.angular, self.driving)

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
        self.act(lambda: self.session.stop_robot(), "robot stopped")

    # -- commands ----------------------------------------------------------------------------

    def action_goto_poi(self) -> None:
        poi_id = self.query_one(PoiList).selected
        if poi_id is None:
            self.notify("no POI to go to yet (the commander designates them)", severity="warning")
            return
        self._goto(poi_id)

    def on_model_table_chosen(self, event: PoiList.Chosen) -> None:
        if isinstance(event.table, PoiList):
            event.stop()
            self._goto(event.key)

    def on_model_table_highlighted(self, event: PoiList.Highlighted) -> None:
        if isinstance(event.table, PoiList):
            poi = self.session.poi(event.key)
            if poi is not None:
                self.map_view.move_cursor_to(poi.x, poi.y)

    def _goto(self, poi_id: str) -> None:
        poi = self.session.poi(poi_id)
        label = f"POI {poi.number}" if poi is not None else poi_id
        self.act(lambda: self.session.goto_poi(None, poi_id), f"going to {label}")
        self.refresh_robots()

    def action_snapshot(self) -> None:
        self.act(lambda: self.session.take_snapshot(), "snapshot commanded")
        self.refresh_robots()

    def action_initial_pose(self) -> None:
        self.start_pick("initial_pose")

    def picked(self, purpose: str, x: float, y: float) -> None:
        if purpose != "initial_pose":
            super().picked(purpose, x, y)
            return
        robot = self.session.robot_view()
        heading = robot.pose.heading if robot is not None and robot.pose is not None else 0.0
        default = str(round(math.degrees(heading)) % 360)

        def heading_given(text: str | None) -> None:
            if text is None:
                self.say("cancelled")
                return
            try:
                degrees = float(text or "0")
            except ValueError:
                self.notify(f"{text!r} is not a number of degrees", severity="error")
                return
            rad = math.radians(degrees)
            self.act(
                lambda: self.session.set_initial_pose(None, x, y, rad),
                f"initial pose sent: ({x:.1f}, {y:.1f}) {degrees:.0f}°",
            )
            self.refresh_robots()

        self.app.push_screen(HeadingDialog(f"at ({x:.1f}, {y:.1f})", default), heading_given)
