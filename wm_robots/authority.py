"""Whom a robot obeys (issue 13, point 5): the verified writer of a command or a velocity.

Pure functions (no node, no I/O): the runner hands them the writer its node verified for the
record (`wmds.aio.Node.writer` of the record's dot origin) and the robot's own member id (its
credential's), and gets back None (obey) or the reason it refuses, one line for the ack.

- A command (``commands`` ``/robots/<robot>/command``): the operator bound to this robot (its
  certificate's `robot` is this robot's member id) or the commander.
- A teleoperation velocity (``teleop`` ``/robots/<robot>/velocity``): the bound operator only.

This is the seed's Table 1, the same as the team's rules (`wmds.services.rules`), which every
member's node already applies before storing a record: the robot's own check is defence in
depth (a node run without the rules, a rule changed by mistake), so it states the model by
itself rather than calling the rules.

The development mode (the robot's node has no credential: `robot` is None, and nobody's
writer is verified) obeys every writer, as before teams had an authority. A robot with a
credential refuses a writer it cannot name (no certificate held for the origin).
"""

from __future__ import annotations

from wmds.services.rules import Writer

COMMANDER = "commander"
OPERATOR = "operator"


def _who(writer: Writer) -> str:
    return f"{writer.name} ({writer.role})"


def _bound(writer: Writer, robot: str) -> bool:
    return writer.role == OPERATOR and writer.robot == robot


def _elsewhere(writer: Writer) -> str:
    if writer.role != OPERATOR:
        return ""
    return f": it is bound to {writer.robot}" if writer.robot else ": it is bound to no robot"


def may_command(writer: Writer | None, robot: str | None) -> str | None:
    """None when the robot whose member id is `robot` obeys a command written by `writer`
    (the operator bound to it, or the commander), else why not.

    `robot` None is the development mode: every command is obeyed."""
    if robot is None:
        return None
    if writer is None:
        return "the command's writer is not a verified member of the team"
    if writer.role == COMMANDER or _bound(writer, robot):
        return None
    why = _elsewhere(writer) or ": only its operator or the commander does"
    return f"{_who(writer)} does not command this robot{why}"


def may_teleoperate(writer: Writer | None, robot: str | None) -> str | None:
    """None when the robot whose member id is `robot` follows a velocity written by `writer`
    (the operator bound to it only), else why not. `robot` None: the development mode."""
    if robot is None:
        return None
    if writer is None:
        return "the velocity's writer is not a verified member of the team"
    if _bound(writer, robot):
        return None
    why = _elsewhere(writer) or ": only its operator does"
    return f"{_who(writer)} does not teleoperate this robot{why}"


__all__ = ["Writer", "may_command", "may_teleoperate"]
