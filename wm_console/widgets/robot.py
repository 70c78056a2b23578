"""`RobotPanel`: the operator's robot: pose, mode, goal and progress, its status message, the
last command and the robot's answer to it, and the teleoperation velocity being sent.

The answer is what the robot's ack says, never what the console hoped: "sent, waiting for the
robot" until an ack for that command arrives, then accepted, in progress (with progress),
done, failed or refused (the reason in red, on its own line). `command_title` and
`ack_sentence` say the same for the status line."""

from __future__ import annotations

import math
from collections.abc import Mapping

from rich.console import Group
from rich.text import Text
from textual.widgets import Static

from wm_console.services import CommandView, RobotView

ACK_STYLE = {
    "refused": "bold red",
    "failed": "bold red",
    "done": "green",
    "accepted": "cyan",
    "in_progress": "cyan",
}
WAITING = "sent, waiting for the robot"
COMMAND_TITLES = {
    "goto_poi": "go to POI",
    "snapshot": "snapshot",
    "initial_pose": "initial pose",
    "explore": "explore",
    "stop": "stop",
}


def command_title(command: CommandView, poi_numbers: Mapping[str, int] | None = None) -> str:
    """``go to POI 2``, ``explore``, ``stop``...: the command as a person says it."""
    title = COMMAND_TITLES.get(command.kind, command.kind)
    if command.kind == "goto_poi":
        number = (poi_numbers or {}).get(command.poi)
        return f"{title} {number}" if number is not None else f"{title} {command.poi}".strip()
    return title


def ack_state_text(state: str, progress: float) -> str:
    if state == "in_progress":
        return f"in progress {progress:.0%}" if progress > 0 else "in progress"
    return state


def ack_sentence(robot: RobotView, poi_numbers: Mapping[str, int] | None = None) -> str | None:
    """What the robot answered to its latest command, in one line ("surveyor refused go to
    POI 1: no path"); None until an ack for that command is held."""
    if robot.command is None or robot.ack is None or not robot.acked:
        return None
    ack = robot.ack
    state = ack_state_text(ack.state, ack.progress)
    if ack.state in ("refused", "failed"):
        state = state.upper()
    text = f"{robot.name}: {command_title(robot.command, poi_numbers)} {state}"
    return f"{text}: {ack.reason}" if ack.reason else text


class RobotPanel(Static):
    """Renders the `RobotView` it is given (`show`) and the velocity (`show_velocity`)."""

    def __init__(self, robot_name: str, *, id: str | None = None) -> None:
        super().__init__(id=id)
        self.robot_name = robot_name
        self.robot: RobotView | None = None
        self.poi_numbers: Mapping[str, int] = {}
        self.velocity: tuple[float, float] = (0.0, 0.0)
        self.driving = False
        self.lines: list[Text] = []

    def on_mount(self) -> None:
        self._draw()

    @property
    def plain(self) -> str:
        """What the panel shows, as plain text (one line per line)."""
        return "\n".join(line.plain for line in self.lines)

    def show(self, robot: RobotView | None, poi_numbers: Mapping[str, int] | None = None) -> None:
        self.robot = robot
        if poi_numbers is not None:
            self.poi_numbers = poi_numbers
        self._draw()

    def show_velocity(self, linear: float, angular: float, driving: bool) -> None:
        if (self.velocity, self.driving) == ((linear, angular), driving):
            return
        self.velocity = (linear, angular)
        self.driving = driving
        self._draw()

    def _draw(self) -> None:
        lines = self._lines()
        if [line.markup for line in lines] == [line.markup for line in self.lines]:
            return
        # The panel is as high as its lines (app.tcss): the layout of the screen is redone
        # only when that may change (another number of lines, or a wrapped line changed);
        # a new pose or progress is a repaint of the panel.
        layout = height_key(lines) != height_key(self.lines)
        self.lines = lines
        self.update(Group(*lines), layout=layout)

    def _lines(self) -> list[Text]:
        r = self.robot
        lines: list[Text] = []
        if r is None:
            lines.append(_line((f"{self.robot_name}: ", "bold"), ("not heard yet", "yellow")))
        else:
            lines.append(_line((r.name, "bold"), f" {r.kind or 'robot'} ", (r.mode or "-", "bold")))
            if r.pose is not None:
                deg = round(math.degrees(r.pose.heading)) % 360
                where = _line(f"({r.pose.x:.1f}, {r.pose.y:.1f}) {deg}°")
                if r.goal is not None:
                    where.append(f"  goal {r.path_progress:.0%}")
                lines.append(where)
            if r.message:
                lines.append(_line((r.message, "italic")))
            if r.command is not None:
                lines.extend(self._command_lines(r, r.command))
        if self.driving:
            linear, angular = self.velocity
            teleop = f"teleop v={linear:+.1f} m/s w={angular:+.1f} rad/s"
            lines.append(_line((teleop, "bold magenta")))
        return lines

    def _command_lines(self, r: RobotView, command: CommandView) -> list[Text]:
        title = command_title(command, self.poi_numbers)
        if not r.acked or r.ack is None:
            return [_line(("▸ ", "bold"), f"{title}: ", (WAITING, "yellow"))]
        ack = r.ack
        state = (ack_state_text(ack.state, ack.progress), ACK_STYLE.get(ack.state, ""))
        shown = _line(("▸ ", "bold"), f"{title}: ", state)
        if ack.reason and ack.state in ("refused", "failed"):
            return [shown, Text(ack.reason, style="red")]  # wraps: the reason is read whole
        if ack.reason:
            shown.append(f" ({ack.reason})", style="dim")
        return [shown]


def height_key(lines: list[Text]) -> tuple[object, ...]:
    """What the panel's height depends on: its number of lines and the text of those that
    wrap (the others are one line each)."""
    return (len(lines), *(line.plain for line in lines if not line.no_wrap))


def _line(*parts: tuple[str, str] | str) -> Text:
    """One line of the panel, cut with an ellipsis when too long."""
    text = Text(no_wrap=True, overflow="ellipsis")
    for part in parts:
        content, style = (part, "") if isinstance(part, str) else part
        text.append(content, style=style)
    return text
