"""The WM Object Database Service: objects of interest (topic ``objects``) and their conflicts.

Objects are created (optionally from a snapshot, which they link to and take the position of),
updated (title, notes, hazard), listed, read and watched. The ``objects`` topic keeps siblings:
two nodes editing one object while apart both keep their version, and every node ends up holding
both. This service never hides that: an object whose key holds several versions is reported as a
`Conflict` listing every version with its author and dot, `update` refuses to write over a
conflict it read, and `resolve` writes one version (chosen or merged by the caller) that
supersedes the versions the caller was shown, so the conflict ends on every node once the
resolution has replicated.

Every write carries the context of the object as its writer read it (`StoredObject.context`,
kept by an editor from the moment it opened): an edit made meanwhile by someone else is never
overwritten unseen; it stays as a sibling, and the object the write returns shows the conflict.
"""

from __future__ import annotations

import builtins
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from typing import Any

from wmds.core.dot import Dot
from wmds.core.events import KeyChanged
from wmds.core.record import Entry, Record
from wmds.core.vclock import EMPTY, VersionVector
from wmds.services import ontology as o
from wmds.services.store import WorldStore
from wmds.services.world import Changes, WorldModel, now_ms, writer_id

EDITABLE = ("title", "notes", "hazard", "snapshot", "x", "y")


class ObjectError(KeyError):
    """An object (or the snapshot it should come from) is not held here."""

    def __str__(self) -> str:
        return str(self.args[0]) if self.args else ""


class ConflictError(ValueError):
    """An update was refused because the object holds concurrent versions: resolve it first."""

    def __init__(self, conflict: Conflict) -> None:
        authors = ", ".join(f"{v.author} ({v.dot})" for v in conflict.versions)
        super().__init__(
            f"object {conflict.object_id!r} has {len(conflict.versions)} concurrent versions"
            f" (by {authors}): resolve it before updating"
        )
        self.conflict = conflict


@dataclass(frozen=True, slots=True)
class ObjectVersion:
    """One version of an object: `value` None means the version is a delete (tombstone) or
    does not follow the ontology (`error` says why); it is still reported, never dropped."""

    object_id: str
    dot: Dot
    value: o.ObjectOfInterest | None
    error: str = ""

    @property
    def author(self) -> str:
        """Who wrote this version: the node (member) id of its dot's origin, which the
        version's signature proves in a team with an authority; never its typed
        `edited_by` (deprecated, ignored)."""
        return writer_id(self.dot.node)

    @property
    def deleted(self) -> bool:
        return self.value is None and not self.error


@dataclass(frozen=True, slots=True)
class Conflict:
    """Concurrent versions of one object, winner first (the deterministic store order)."""

    object_id: str
    versions: tuple[ObjectVersion, ...]

    @property
    def authors(self) -> list[str]:
        return [version.author for version in self.versions]


@dataclass(frozen=True, slots=True)
class StoredObject:
    """An object as held here: the winning version and, if concurrent edits exist, all of them.

    `context` is what this read saw: hand it back to `update` or `resolve`. An object returned
    by a write names the version it wrote (`written`); any other version is one its writer
    had not read."""

    object_id: str
    versions: tuple[ObjectVersion, ...]
    context: VersionVector = field(default=EMPTY, compare=False, repr=False)
    written: Dot | None = field(default=None, compare=False)

    @property
    def current(self) -> ObjectVersion:
        return self.versions[0]

    @property
    def value(self) -> o.ObjectOfInterest | None:
        """The winner's value (what to display, marked as disputed when `conflict` is set)."""
        return self.versions[0].value

    @property
    def conflict(self) -> Conflict | None:
        if len(self.versions) < 2:
            return None
        return Conflict(self.object_id, self.versions)

    @property
    def deleted(self) -> bool:
        return all(version.deleted for version in self.versions)

    @property
    def unseen(self) -> tuple[ObjectVersion, ...]:
        """The versions other than the one this write made (empty unless a write returned
        it): edits made meanwhile that its writer had not read."""
        if self.written is None:
            return ()
        return tuple(v for v in self.versions if v.dot != self.written)


@dataclass(frozen=True, slots=True)
class ObjectChange:
    """An object changed (`obj` None if nothing is held for it any more)."""

    object_id: str
    obj: StoredObject | None
    local: bool

    @property
    def conflict(self) -> Conflict | None:
        return None if self.obj is None else self.obj.conflict


class ObjectDatabase:
    """``db = ObjectDatabase(node); oid = db.create("barrel", hazard=True)``."""

    def __init__(self, store: WorldStore | WorldModel) -> None:
        self.world = store if isinstance(store, WorldModel) else WorldModel(store)

    # -- writes ----------------------------------------------------------------------------

    def create(
        self, title: str, *, notes: str = "", hazard: bool = False, snapshot: str = "",
        x: float | None = None, y: float | None = None, object_id: str | None = None,
    ) -> StoredObject:  # fmt: skip
        """Create an object; `snapshot` links it to a snapshot id (not checked: the snapshot
        may not have reached this node yet). See `create_from_snapshot`."""
        object_id = object_id or o.new_id("obj")
        if self.world.get(o.OBJECTS, o.object_key(object_id)) is not None:
            raise ValueError(f"object {object_id!r} exists already")
        me = self.world.node_id
        value = o.build(
            o.ObjectOfInterest, o.OBJECTS, o.object_key(object_id),
            title=title, notes=notes, hazard=hazard, snapshot=snapshot, x=x, y=y,
            created_by=me, edited_by=me, edited_ms=now_ms(),
        )  # fmt: skip
        return self._write(object_id, value, EMPTY)  # supersedes nothing

    def create_from_snapshot(
        self, snapshot_id: str, title: str, *, notes: str = "", hazard: bool = False,
        object_id: str | None = None,
    ) -> StoredObject:  # fmt: skip
        """Create an object from a snapshot held here: linked to it, at the robot's pose."""
        shot = self.world.read(o.SNAPSHOTS, o.snapshot_key(snapshot_id), o.SnapshotValue)
        if shot is None:
            raise ObjectError(f"snapshot {snapshot_id!r} is not held here")
        return self.create(
            title, notes=notes, hazard=hazard, snapshot=snapshot_id, x=shot.x, y=shot.y,
            object_id=object_id,
        )  # fmt: skip

    def update(
        self, object_id: str, *, title: str | None = None, notes: str | None = None,
        hazard: bool | None = None, context: VersionVector | None = None,
    ) -> StoredObject:  # fmt: skip
        """Change some fields of the object as read with `context` (a `StoredObject.context`;
        without one, as held now). The write supersedes exactly those versions: one written
        meanwhile stays as a sibling, and the object returned shows both (`conflict`,
        `unseen`). `ConflictError` if what was read holds concurrent versions (writing over
        them would drop the others' edits: `resolve` instead)."""
        obj = self._require(object_id)
        if context is None:
            context = obj.context
        read = tuple(v for v in obj.versions if context.covers(v.dot))
        if len(read) > 1:
            raise ConflictError(Conflict(object_id, read))
        # The version read, if nobody superseded it since; else the fields held now.
        base = read[0].value if read else obj.value
        if base is None:
            raise ObjectError(f"object {object_id!r} was deleted")
        changes: dict[str, Any] = {"title": title, "notes": notes, "hazard": hazard}
        return self._write(object_id, self._edited(object_id, base, changes), context)

    def resolve(
        self, object_id: str, chosen: ObjectVersion | o.ObjectOfInterest | Mapping[str, Any],
        *, context: VersionVector | None = None,
    ) -> StoredObject:  # fmt: skip
        """Write one version superseding the versions of `object_id` the caller was shown
        (`context`, the `StoredObject.context` of the conflict shown; without one, every
        version held now). A version that arrived after stays: the object returned shows
        it (`unseen`).

        `chosen` is one of the conflict's versions, a whole value, or the fields to set on top
        of the winning version (a merge the caller made). The result is edited by this node;
        `created_by` is kept from the versions held.
        """
        obj = self._require(object_id)
        if context is None:
            context = obj.context
        live = [v.value for v in obj.versions if v.value is not None]
        if isinstance(chosen, ObjectVersion):
            if chosen.object_id != object_id or chosen.value is None:
                raise ValueError("the chosen version must be a live version of this object")
            base, changes = chosen.value, {}
        elif isinstance(chosen, o.ObjectOfInterest):
            base, changes = chosen, {}
        else:
            if not live:
                raise ObjectError(f"object {object_id!r} has no live version to merge onto")
            unknown = set(chosen) - set(EDITABLE)
            if unknown:
                raise ValueError(f"cannot set {sorted(unknown)}: editable fields are {EDITABLE}")
            base, changes = live[0], dict(chosen)
        if live:
            changes["created_by"] = live[0].created_by
        return self._write(object_id, self._edited(object_id, base, changes), context)

    # -- reads -----------------------------------------------------------------------------

    def get(self, object_id: str) -> StoredObject | None:
        """The object with every version held; None if never held or deleted everywhere."""
        entry = self.world.get(o.OBJECTS, o.object_key(object_id))
        obj = _stored(object_id, entry) if entry is not None else None
        return None if obj is None or obj.deleted else obj

    def list(self) -> builtins.list[StoredObject]:
        """Every object held (deleted ones left out), by id."""
        found = []
        for key in self.world.keys(o.OBJECTS, o.OBJECTS_PREFIX):
            obj = self.get(o.key_param(o.OBJECTS, key, "id"))
            if obj is not None:
                found.append(obj)
        return found

    def conflicts(self) -> builtins.list[Conflict]:
        return [c for obj in self.list() if (c := obj.conflict) is not None]

    def watch(self) -> Changes[ObjectChange]:
        """Changes of objects from now on, local and remote, each with its conflict if any
        (``async for change in db.watch()``; ends when the node stops)."""

        def convert(change: KeyChanged) -> ObjectChange:
            object_id = o.key_param(o.OBJECTS, change.key, "id")
            obj = _stored(object_id, change.entry) if change.entry is not None else None
            return ObjectChange(object_id, obj, change.local)

        return Changes(self.world.watch(o.OBJECTS, o.OBJECTS_PREFIX), convert)

    # -- helpers ---------------------------------------------------------------------------

    def _require(self, object_id: str) -> StoredObject:
        entry = self.world.get(o.OBJECTS, o.object_key(object_id))
        if entry is None:
            raise ObjectError(f"object {object_id!r} is not held here")
        return _stored(object_id, entry)

    def _edited(
        self, object_id: str, base: o.ObjectOfInterest, changes: Mapping[str, Any]
    ) -> o.ObjectOfInterest:
        fields = base.model_dump()
        fields.update({k: v for k, v in changes.items() if v is not None})
        fields.update(edited_by=self.world.node_id, edited_ms=now_ms())
        return o.build(o.ObjectOfInterest, o.OBJECTS, o.object_key(object_id), **fields)

    def _write(
        self, object_id: str, value: o.ObjectOfInterest, context: VersionVector
    ) -> StoredObject:
        """Write `value` over what `context` covers; the object as it now stands."""
        key = o.object_key(object_id)
        record = self.world.put(o.OBJECTS, key, value, context)
        entry = self.world.get(o.OBJECTS, key)
        if entry is None or all(v.dot != record.dot for v in entry.versions):
            entry = Entry(o.OBJECTS, key, (record,))
        stored = _stored(object_id, entry)
        return replace(stored, written=record.dot)


def _version(object_id: str, record: Record) -> ObjectVersion:
    if record.value is None:
        return ObjectVersion(object_id, record.dot, None)
    try:
        value = o.parse(o.OBJECTS, record.key, record.value)
    except o.OntologyError as exc:
        return ObjectVersion(object_id, record.dot, None, str(exc))
    assert isinstance(value, o.ObjectOfInterest)
    return ObjectVersion(object_id, record.dot, value)


def _stored(object_id: str, entry: Entry) -> StoredObject:
    versions = tuple(_version(object_id, r) for r in entry.versions)
    return StoredObject(object_id, versions, entry.context)
