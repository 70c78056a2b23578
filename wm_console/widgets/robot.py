"""`RobotPanel`: the operator's robot: pose, mode, goal and progress, latest command and ack,
and the teleoperation velocity being sent."""

from __future__ import annotations

import math

from rich.text import Text
from textual.widgets import Static

from wm_console.services import RobotView

ACK_STYLE = {"refused": "bold red", "failed": "bold red", "done": "green", "accepted": "cyan"}


class RobotPanel(Static):
    def __init__(self, robot_name: str, *, id: str | None = None) -> None:
        super().__init__(id=id)
        self.robot_name = robot_name
        self.robot: RobotView | None = None
        self.velocity: tuple[float, float] = (0.0, 0.0)
        self.driving = False

    def on_mount(self) -> None:
        self._draw()

    def show(self, robot: RobotView | None) -> None:
        self.robot = robot
        self._draw()

    def show_velocity(self, linear: float, angular: float, driving: bool) -> None:
        self.velocity = (linear, angular)
        self.driving = driving
        self._draw()

    def _draw(self) -> None:
        r = self.robot
        text = Text()
        if r is None:
            text.append(f"{self.robot_name}: ", style="bold")
            text.append("not heard yet", style="yellow")
        else:
            text.append(f"{r.name}", style="bold")
            text.append(f" {r.kind or 'robot'} {r.mode or '-'}")
            if r.pose is not None:
                deg = round(math.degrees(r.pose.heading)) % 360
                text.append(f"\n({r.pose.x:.1f}, {r.pose.y:.1f}) {deg}°")
            if r.goal is not None:
                text.append(f" goal {r.path_progress:.0%}")
            if r.message:
                text.append(f"\n{r.message}", style="italic")
            if r.command is not None:
                text.append(f"\ncmd {r.command.kind}")
                if r.acked and r.ack is not None:
                    style = ACK_STYLE.get(r.ack.state, "")
                    text.append(f": {r.ack.state}", style=style)
                    if r.ack.reason:
                        text.append(f" ({r.ack.reason})", style=style)
                else:
                    text.append(": waiting for ack", style="yellow")
        linear, angular = self.velocity
        if self.driving:
            text.append(f"\nteleop v={linear:+.1f} w={angular:+.1f}", style="bold magenta")
        self.update(text)
