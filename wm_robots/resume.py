"""What a restarted robot resumes from: owns the choice of its start pose (its last stored
self-location, when that is a pose the world allows, else the spawn pose, saying why) and the
rule that ends the wait for the team's map at start.

A robot's node keeps its records in its data directory, so a robot started again holds its own
last ``positions`` record (``/nodes/<node id>/location``, written by the robot itself,
``source`` ``self-located``): the simulated truth and the localisation start there. A record
written by another node (an estimate, a manual position) is no pose of the robot's own and is
not resumed from; who wrote it is its dot's origin (`wmds.services.world.writer_id`). Pure
functions over records and peer states: the runner does the reading.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass

from wm_robots.world import World
from wmds.aio import PeerStatus
from wmds.core.record import Entry
from wmds.services import ontology as o
from wmds.services.world import writer_id

Pose3 = tuple[float, float, float]
HEAR_TEAM = 2.5  # beacon intervals a starting node gives its peers to be heard


@dataclass(frozen=True, slots=True)
class StartPose:
    """Where a robot starts: the pose, whether it resumed a stored one, and a note saying which
    (or why the stored one was not used)."""

    pose: Pose3
    resumed: bool
    note: str


def stored_pose(entry: Entry | None, node_id: str) -> tuple[Pose3 | None, str]:
    """The robot's own last pose in its ``positions`` entry, or None with the reason (empty
    when nothing is stored)."""
    if entry is None or entry.value is None:
        return None, ""
    # A member's store writes under an epoch origin (``<node id>.<epoch>``): it is still its.
    mine = (r for r in entry.versions if writer_id(r.dot.node) == node_id and r.value)
    record = next(mine, None)
    if record is None:
        return None, "its stored location was written by another node"
    try:
        location = o.parse(o.POSITIONS, record.key, record.value)
    except o.OntologyError as exc:
        return None, f"its stored location is malformed ({exc})"
    if not isinstance(location, o.Location) or location.source != "self-located":
        return None, "its stored location is not a self-location"
    return (float(location.x), float(location.y), float(location.heading)), ""


def pose_problem(world: World, pose: Pose3, radius: float) -> str | None:
    """Why a robot of `radius` cannot stand at `pose` in `world` (None if it can)."""
    x, y, heading = pose
    if not all(math.isfinite(v) for v in pose):
        return f"({x}, {y}, {heading}) is not a finite pose"
    if not world.in_bounds(x, y):
        return f"({x:.2f}, {y:.2f}) is outside the world's bounds"
    if not world.is_free(x, y, radius):
        return f"({x:.2f}, {y:.2f}) is inside a wall or an obstacle"
    return None


def choose_start(
    world: World, entry: Entry | None, node_id: str, spawn: Pose3, radius: float
) -> StartPose:
    """The stored pose of the robot `node_id` if `world` allows it, else `spawn`."""
    pose, why = stored_pose(entry, node_id)
    if pose is not None:
        problem = pose_problem(world, pose, radius)
        if problem is None:
            note = f"resumed at its stored pose ({pose[0]:.2f}, {pose[1]:.2f}, {pose[2]:.2f})"
            return StartPose(pose, True, note)
        why = f"its stored pose {problem}"
    note = f"at its spawn pose ({spawn[0]:.2f}, {spawn[1]:.2f}, {spawn[2]:.2f})"
    return StartPose(spawn, False, f"{note}: {why}" if why else note)


def map_settled(
    peers: Iterable[PeerStatus], held: bool, elapsed: float, beacon_interval: float
) -> bool:
    """Whether the wait for the team's map at start may end: no peer heard holding the map
    topic knows map records this node lacks, and either a map is held or the team had the
    time to be heard (`HEAR_TEAM` beacon intervals)."""
    for peer in peers:
        sync = peer.sync.get(o.MAP)
        if sync is not None and not sync.caught_up:
            return False
    return held or elapsed >= HEAR_TEAM * beacon_interval


__all__ = ["HEAR_TEAM", "StartPose", "choose_start", "map_settled", "pose_problem", "stored_pose"]
