"""The console's services: the part of the console that talks to the world model (no Textual).

`ConsoleSession` turns a node's local store into the immutable view models of
`wm_console.services.models`, performs each role's actions (refusing with `ActionRefused`
what the role may not do) and reports changes as coalesced past-tense notices. Its queries
read an in-memory mirror of the store (`wm_console.services.readmodel`), kept current by its
watches: dict lookups, never a read of the store or the network.
"""

from __future__ import annotations

from wm_console.services.models import (
    ActionError,
    ActionFailed,
    ActionRefused,
    AlertsChanged,
    AlertView,
    AnnotationsChanged,
    CommandView,
    GridView,
    MapChanged,
    NodesChanged,
    NodeStatus,
    Notice,
    ObjectsChanged,
    OperationChanged,
    OperationView,
    Poi,
    PoisChanged,
    Pose,
    PositionsChanged,
    ProposalsChanged,
    ProposalView,
    RobotsChanged,
    RobotView,
    SnapshotsChanged,
    SnapshotView,
    StoredObject,
    TrustView,
    WriterView,
)
from wm_console.services.session import (
    PERMISSIONS,
    ChangeFeed,
    ConsoleSession,
    ObjectInConflict,
)

__all__ = [
    "PERMISSIONS",
    "ActionError",
    "ActionFailed",
    "ActionRefused",
    "AlertView",
    "AlertsChanged",
    "AnnotationsChanged",
    "ChangeFeed",
    "CommandView",
    "ConsoleSession",
    "GridView",
    "MapChanged",
    "NodeStatus",
    "NodesChanged",
    "Notice",
    "ObjectInConflict",
    "ObjectsChanged",
    "OperationChanged",
    "OperationView",
    "Poi",
    "PoisChanged",
    "Pose",
    "PositionsChanged",
    "ProposalView",
    "ProposalsChanged",
    "RobotView",
    "RobotsChanged",
    "SnapshotView",
    "SnapshotsChanged",
    "StoredObject",
    "TrustView",
    "WriterView",
]
