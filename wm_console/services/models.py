"""Typed, immutable view models of the world model for the console's widgets.

Every model here is a frozen dataclass built by `wm_console.services.session.ConsoleSession`
from the local store; widgets render them and never see records, keys or the network. Names
are resolved to display names where the team info is held (``*_name`` fields fall back to the
node id). Who did something (``changed_by``, ``command_holder``, ``designated_by``,
``set_by``, ``issued_by``, ``edited_by``, ``author``) is always the writer of the version
shown (`WriterView`: verified from its certificate, or announced and marked unverified in the
development mode), never the value's typed field of that name. Times are this node's view:
``*_ms`` are writers' wall clocks (display only), ``last_heard_s`` is seconds since a peer was
last heard (monotonic, from the node; for a TAK user, which sends no beacons, since this
console last saw its location change).
What comes from TAK (a `wm-cot` gateway writing for the ATAK users it hears) is marked by its
writer, the gateway: `NodeStatus.via` / `is_tak`, `AlertView.from_tak`, and the POIs proposed
on TAK (`ProposalView`), which the commander accepts or dismisses.

Also here: the change notices `ConsoleSession.changes()` yields (past tense, coalesced: a
notice merged with a later one of the same kind carries the union of what changed), and the
errors the session's actions raise (`ActionRefused` for permissions, `ActionFailed` for bad
input or things not held here; both are `ActionError`, whose message is meant for the user).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Literal

from wmds.core.vclock import EMPTY, VersionVector

if TYPE_CHECKING:  # (numpy is imported once a map is held, not with the console's first screen)
    import numpy as np
    import numpy.typing as npt

ConsoleRole = Literal["commander", "operator", "analyst"]
ROLES: tuple[ConsoleRole, ...] = ("commander", "operator", "analyst")
TAK_ROLE = "tak"  # the role of a TAK user's info (a gateway writes it; `wmds.services.rules`)
EXCERPT_MAX = 60  # characters of notes shown in a table


# -- errors ------------------------------------------------------------------------------------


class ActionError(Exception):
    """An action of the console could not be done; ``str(error)`` is for the user."""


class ActionRefused(ActionError):
    """The role (or the command state) does not allow the action, e.g. "only the commander
    holding command can start the operation"."""


class ActionFailed(ActionError):
    """The action is allowed but its input is bad or what it needs is not held here."""


# -- writers and trust -------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class WriterView:
    """Who wrote a version: the member of its dot's origin, never a field the writer typed.

    `verified`: the name and role are the member's certificate's (the version's signature
    was checked against the team authority). Otherwise (the development mode, team key
    only) they are what that node announced, and `text` says so."""

    node_id: str
    name: str
    role: str = ""
    verified: bool = False

    @property
    def text(self) -> str:
        """``"commander (commander)"`` when verified, ``"commander (unverified)"`` if not."""
        if not self.verified:
            return f"{self.name} (unverified)"
        return f"{self.name} ({self.role})" if self.role else self.name


@dataclass(frozen=True, slots=True)
class TrustView:
    """Whose records this console's node believes (`ConsoleSession.trust`).

    `verified`: every record's writer is checked (a member's credential); `title` is short
    (the node view's title), `line` the node's own one-line description (`wmds status`)."""

    verified: bool
    title: str
    line: str = ""
    insecure: bool = False


# -- people, nodes, alerts, operation ----------------------------------------------------------


@dataclass(frozen=True, slots=True)
class Pose:
    """A position in the map frame (metres, heading in radians counter-clockwise from +x)."""

    x: float
    y: float
    heading: float = 0.0
    source: str = ""  # "self-located", "estimate", "manual" ("" when not known)
    stamp_ms: int = 0


@dataclass(frozen=True, slots=True)
class NodeStatus:
    """One node of the team as the node view shows it."""

    node_id: str
    name: str
    role: str  # "" until the node's info (or beacon) is held
    is_self: bool
    alert_active: bool = False
    alert_reason: str = ""
    last_heard_s: float | None = None  # 0 for this node; None if never heard (info only)
    caught_up: bool = True  # on every topic both hold; False for a node not heard (live node)
    behind: int = 0  # about this many updates behind, summed over topics
    robot_kind: str = ""
    pose: Pose | None = None
    stale: bool = False  # not heard for a while (the view dims it); never for this node
    lost: bool = False  # not heard for the peer timeout, kept as a robot or for its alert
    # Who wrote its info when that is not the node itself: the gateway bringing in a TAK user
    via: WriterView | None = None
    # What this view read of the node's alert: clearing it clears exactly that.
    alert_context: VersionVector = field(default=EMPTY, compare=False, repr=False)

    @property
    def is_robot(self) -> bool:
        return self.role in ("robot", "sim")

    @property
    def is_tak(self) -> bool:
        """A TAK user (an ATAK phone) a gateway brings in: no node, no beacons of its own."""
        return self.role == TAK_ROLE and self.via is not None

    @property
    def via_text(self) -> str:
        """``"TAK via gw-1"`` (``"TAK via gw-1, unverified"``); "" for a member's node."""
        return tak_via(self.via) if self.is_tak else ""

    @property
    def sync_text(self) -> str:
        """``"caught up"`` or ``"behind 12"`` (``"-"`` for this node)."""
        if self.is_self:
            return "-"
        return "caught up" if self.caught_up else f"behind {self.behind}"


@dataclass(frozen=True, slots=True)
class AlertView:
    """A node's alert; `set_by` is the writer of the version shown (who raised or cleared
    it), `set_by_name` its name."""

    node_id: str
    node_name: str
    active: bool
    reason: str
    set_by: str
    set_by_name: str
    set_by_writer: WriterView | None = None
    node_role: str = ""  # the role the node's info names ("tak": a TAK user)

    @property
    def from_tak(self) -> bool:
        """Raised for a TAK user by a gateway (a TAK emergency), not by a member's node."""
        writer = self.set_by_writer
        return self.node_role == TAK_ROLE and writer is not None and writer.node_id != self.node_id

    @property
    def source_text(self) -> str:
        """Whose alert it is: ``"Alpha (TAK via gw-1)"``, or the node's name."""
        if self.from_tak:
            return f"{self.node_name} ({tak_via(self.set_by_writer)})"
        return self.node_name


@dataclass(frozen=True, slots=True)
class OperationView:
    """The operation indicator and who holds command: the writers of the operation state
    and of the command holder's record (never their typed fields)."""

    running: bool = False
    changed_by: str = ""  # node id of who started or stopped it, "" if never set
    changed_by_name: str = ""
    command_holder: str = ""  # node id, "" if nobody holds command
    command_holder_name: str = ""
    holds_command: bool = False  # this console's node holds command
    changed_by_writer: WriterView | None = None
    command_holder_writer: WriterView | None = None

    @property
    def changed_text(self) -> str:
        """``"started by commander (commander)"`` (``"stopped by ..."``); "" if never set."""
        writer = self.changed_by_writer
        if writer is None:
            return ""
        return f"{'started' if self.running else 'stopped'} by {writer.text}"

    @property
    def command_text(self) -> str:
        """``"command: commander (commander)"``, ``"command: you"``, ``"command: nobody"``."""
        holder = self.command_holder_writer
        if holder is None:
            return "command: nobody"
        return "command: you" if self.holds_command else f"command: {holder.text}"

    @property
    def summary(self) -> str:
        """What the operation indicator says beside its badge: who started (stopped) it and
        who holds command, e.g. ``"started by commander (commander), who holds command"``
        or ``"stopped by cmdr-1 (unverified) · command: you"`` (on the holder's console)."""
        changed = self.changed_text
        if not changed:
            return self.command_text
        holder = self.command_holder_writer
        writer = self.changed_by_writer
        if (
            not self.holds_command
            and holder is not None
            and writer is not None
            and holder.node_id == writer.node_id
        ):
            return f"{changed}, who holds command"
        return f"{changed} · {self.command_text}"


# -- pois --------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class Poi:
    """A point of interest; `number` is for display ("POI 3") and is the same on every node
    (creation order for the ids the console makes, see `ConsoleSession.pois`)."""

    poi_id: str
    number: int
    label: str
    x: float
    y: float
    status: str
    designated_by: str  # the writer of the version shown: who designated it (or last changed it)
    designated_by_name: str
    distance: float | None = None  # metres to the robot the list was sorted for
    coverage: float | None = None  # fraction of known map cells around it (None: no map)
    designated_by_writer: WriterView | None = None
    # What this view read of the POI: a change made from it supersedes exactly that.
    context: VersionVector = field(default=EMPTY, compare=False, repr=False)


@dataclass(frozen=True, slots=True)
class ProposalView:
    """A POI proposed from outside the team (a marker a TAK user placed, brought in by a
    gateway), for the commander to accept as a POI or dismiss. `proposed_by_writer` is the
    writer of the version shown (the gateway); `callsign` is who marked it, as TAK names them
    (a typed field: shown as what TAK says, never as a writer)."""

    proposal_id: str
    label: str
    x: float
    y: float
    callsign: str = ""
    source: str = "tak"
    proposed_by_writer: WriterView | None = None
    # What this view read of it: accepting or dismissing it supersedes exactly that.
    context: VersionVector = field(default=EMPTY, compare=False, repr=False)

    @property
    def via_text(self) -> str:
        """``"TAK via gw-1"``: where it came from."""
        return tak_via(self.proposed_by_writer)

    @property
    def title(self) -> str:
        """``"door (Alpha)"``: its label and who marked it."""
        label = self.label or f"({self.x:.1f}, {self.y:.1f})"
        return f"{label} ({self.callsign})" if self.callsign else label


# -- objects, snapshots ------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class ObjectVersionView:
    """One concurrent version of an object (`dot` identifies it for `resolve_object`);
    `author` is its writer (`author_writer`), `author_name` that writer's name."""

    dot: str
    author: str
    author_name: str
    deleted: bool
    title: str = ""
    notes: str = ""
    hazard: bool = False
    edited_ms: int = 0
    error: str = ""  # why a version outside the ontology could not be read
    author_writer: WriterView | None = None

    @property
    def author_text(self) -> str:
        return self.author_writer.text if self.author_writer is not None else self.author_name


@dataclass(frozen=True, slots=True)
class StoredObject:
    """An object of interest as the Stored Objects table and editor show it. When `conflict`
    is set, the fields are the winning version's and `versions` lists every one."""

    object_id: str
    title: str
    hazard: bool
    notes: str
    notes_excerpt: str
    edited_by: str  # the writer of the version shown (`edited_by_writer`)
    edited_by_name: str
    edited_ms: int
    seen_ms: int  # when the snapshot it came from was taken (edited_ms if none is held)
    snapshot_id: str = ""
    x: float | None = None
    y: float | None = None
    conflict: bool = False
    versions: tuple[ObjectVersionView, ...] = ()
    # What this view read: an edit or resolution made from it supersedes exactly these
    # versions (a version written meanwhile stays, as a conflict to resolve).
    context: VersionVector = field(default=EMPTY, compare=False, repr=False)
    written: str = ""  # returned by a save: the dot of the version it wrote
    edited_by_writer: WriterView | None = None

    @property
    def edited_by_text(self) -> str:
        """Who wrote the version shown: ``"analyst (analyst)"``, ``"analyst (unverified)"``."""
        return (
            self.edited_by_writer.text if self.edited_by_writer is not None else self.edited_by_name
        )

    @property
    def unseen(self) -> tuple[ObjectVersionView, ...]:
        """After a save: the versions its writer had not read (changed meanwhile)."""
        if not self.written:
            return ()
        return tuple(v for v in self.versions if v.dot != self.written)


@dataclass(frozen=True, slots=True)
class SnapshotView:
    """A snapshot for the map markers and the list; the full JPEG is read on demand
    (`ConsoleSession.snapshot_jpeg`). `robot` and `robot_name` are who stored it (the
    writer of its version, `taken_by_writer`), not the robot its value names."""

    snapshot_id: str
    robot: str
    robot_name: str
    pose: Pose
    poi: str
    taken_ms: int
    width: int
    height: int
    thumbnail: bytes = field(repr=False)
    taken_by_writer: WriterView | None = None

    @property
    def taken_by_text(self) -> str:
        """``"mapper (robot)"``, ``"mapper (unverified)"``."""
        writer = self.taken_by_writer
        return writer.text if writer is not None else self.robot_name


# -- annotations -------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class AnnotationView:
    """One version of an annotation of the map (the Annotated 2D Grid): grid cells ``x0..x1``
    x ``y0..y1`` (inclusive; one cell when `kind` is ``cell``) labelled ``hazard``,
    ``blocked`` or ``text``. `author` is the writer of this version (`author_writer`), never
    the value's typed ``author``. Concurrent versions of one id are each a view of their own
    (`versions` > 1: a conflict), sharing the `context` that removing the id supersedes."""

    annotation_id: str
    kind: str
    x0: int
    y0: int
    x1: int
    y1: int
    label: str
    text: str
    author: str
    author_name: str
    dot: str = ""
    versions: int = 1  # how many versions of this id are held (siblings included)
    author_writer: WriterView | None = None
    context: VersionVector = field(default=EMPTY, compare=False, repr=False)

    @property
    def conflict(self) -> bool:
        return self.versions > 1

    @property
    def author_text(self) -> str:
        """``"analyst (analyst)"``, ``"analyst (unverified)"``."""
        writer = self.author_writer
        return writer.text if writer is not None else self.author_name

    @property
    def cells_text(self) -> str:
        """``"cell (12, 40)"`` or ``"12..20 x 40..44"`` (grid cells)."""
        if (self.x0, self.y0) == (self.x1, self.y1):
            return f"cell ({self.x0}, {self.y0})"
        return f"{self.x0}..{self.x1} x {self.y0}..{self.y1}"


# -- robots ------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class AckView:
    command_id: str
    state: str  # "accepted", "refused", "in_progress", "done", "failed"
    reason: str = ""
    progress: float = 0.0


@dataclass(frozen=True, slots=True)
class CommandView:
    command_id: str
    kind: str
    poi: str = ""
    issued_by: str = ""  # the writer of the command (`issued_by_writer`), "" if not known
    issued_by_writer: WriterView | None = None


@dataclass(frozen=True, slots=True)
class RobotView:
    """A robot of the team: pose, what it is doing, its latest command and the ack to it."""

    node_id: str
    name: str
    kind: str  # "mapper", "surveyor" or ""
    pose: Pose | None
    mode: str = ""  # "" until the robot published a status
    message: str = ""
    goal: Pose | None = None
    goal_poi: str = ""
    path_progress: float = 0.0
    command: CommandView | None = None
    ack: AckView | None = None

    @property
    def acked(self) -> bool:
        """The latest ack answers the latest command."""
        return (
            self.command is not None
            and self.ack is not None
            and self.ack.command_id == self.command.command_id
        )


# -- map ---------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True, eq=False)
class GridView:
    """A read-only copy of the occupancy grid (int8 ``[gy, gx]``: -1 unknown, 0..100) with its
    geometry; satisfies `wm_console.rendering.grid.GridGeometry`."""

    grid: npt.NDArray[np.int8] = field(repr=False)
    resolution: float
    origin_x: float
    origin_y: float
    tile_size: int

    @property
    def width(self) -> int:
        return int(self.grid.shape[1])

    @property
    def height(self) -> int:
        return int(self.grid.shape[0])


# -- change notices ----------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class Notice:
    """Something the console shows changed; `merge` coalesces two notices of one kind."""

    def merge(self, later: Notice) -> Notice:
        return later


@dataclass(frozen=True, slots=True)
class NodesChanged(Notice):
    """Team info, alerts, people's positions or peers' sync state changed."""


@dataclass(frozen=True, slots=True)
class AlertsChanged(Notice):
    nodes: frozenset[str] = frozenset()

    def merge(self, later: Notice) -> Notice:
        assert isinstance(later, AlertsChanged)
        return AlertsChanged(self.nodes | later.nodes)


@dataclass(frozen=True, slots=True)
class OperationChanged(Notice):
    """The operation state or the command holder changed."""


@dataclass(frozen=True, slots=True)
class PoisChanged(Notice):
    pois: frozenset[str] = frozenset()

    def merge(self, later: Notice) -> Notice:
        assert isinstance(later, PoisChanged)
        return PoisChanged(self.pois | later.pois)


@dataclass(frozen=True, slots=True)
class ProposalsChanged(Notice):
    """POI proposals (from TAK) came, moved, or were accepted or dismissed."""

    proposals: frozenset[str] = frozenset()

    def merge(self, later: Notice) -> Notice:
        assert isinstance(later, ProposalsChanged)
        return ProposalsChanged(self.proposals | later.proposals)


@dataclass(frozen=True, slots=True)
class PositionsChanged(Notice):
    """Nodes moved (people and robots; robots also raise `RobotsChanged`)."""

    nodes: frozenset[str] = frozenset()

    def merge(self, later: Notice) -> Notice:
        assert isinstance(later, PositionsChanged)
        return PositionsChanged(self.nodes | later.nodes)


@dataclass(frozen=True, slots=True)
class RobotsChanged(Notice):
    """A robot's pose, status, command or ack changed."""

    robots: frozenset[str] = frozenset()

    def merge(self, later: Notice) -> Notice:
        assert isinstance(later, RobotsChanged)
        return RobotsChanged(self.robots | later.robots)


@dataclass(frozen=True, slots=True)
class MapChanged(Notice):
    """These tiles changed, or the whole map when `reloaded` (a new meta)."""

    tiles: frozenset[tuple[int, int]] = frozenset()
    reloaded: bool = False

    def merge(self, later: Notice) -> Notice:
        assert isinstance(later, MapChanged)
        return MapChanged(self.tiles | later.tiles, self.reloaded or later.reloaded)


@dataclass(frozen=True, slots=True)
class AnnotationsChanged(Notice):
    annotations: frozenset[str] = frozenset()

    def merge(self, later: Notice) -> Notice:
        assert isinstance(later, AnnotationsChanged)
        return AnnotationsChanged(self.annotations | later.annotations)


@dataclass(frozen=True, slots=True)
class ObjectsChanged(Notice):
    objects: frozenset[str] = frozenset()
    conflicts: frozenset[str] = frozenset()  # of `objects`, those now in conflict

    def merge(self, later: Notice) -> Notice:
        assert isinstance(later, ObjectsChanged)
        objects = self.objects | later.objects
        conflicts = (self.conflicts - later.objects) | later.conflicts
        return ObjectsChanged(objects, conflicts)


@dataclass(frozen=True, slots=True)
class SnapshotsChanged(Notice):
    snapshots: frozenset[str] = frozenset()

    def merge(self, later: Notice) -> Notice:
        assert isinstance(later, SnapshotsChanged)
        return SnapshotsChanged(self.snapshots | later.snapshots)


def tak_via(writer: WriterView | None) -> str:
    """``"TAK via gw-1"`` for what gateway `writer` brought in (``"TAK via gw-1,
    unverified"`` in the development mode)."""
    if writer is None:
        return "TAK"
    return f"TAK via {writer.name}" + ("" if writer.verified else ", unverified")


def excerpt(text: str, limit: int = EXCERPT_MAX) -> str:
    """The first line of `text`, cut to `limit` characters with an ellipsis."""
    first = text.strip().splitlines()[0] if text.strip() else ""
    if len(first) > limit or (first and first != text.strip()):
        return first[: limit - 1].rstrip() + "…"
    return first
