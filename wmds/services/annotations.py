"""WM Annotated 2D Grid Service, the annotation part: owns labels on grid cells and rectangular
regions ("hazard", "blocked", free text), with their author, in topic ``annotations``.

Records: ``/annotations/<id>`` -> ``{kind, x0, y0, x1, y1, label, text, author}``; `kind` is
``cell`` (x0 == x1, y0 == y1) or ``region``; x/y are grid cells (gx, gy of the ``map`` topic's
grid, see `wmds.services.grid`), inclusive, x0 <= x1 and y0 <= y1. The topic keeps siblings:
two people annotating the same id while apart both keep their version, and `list` returns
every sibling (`AnnotationVersions.conflict` says so); a later local write of that id (an edit)
supersedes the versions its writer read (`AnnotationVersions.context`), and keeps one written
meanwhile. Removing writes a tombstone over what was read.
"""

from __future__ import annotations

import re
import secrets
from collections.abc import AsyncIterator
from dataclasses import dataclass, field
from typing import Any, Final

from wmds.core.events import KeyChanged
from wmds.core.ids import Value
from wmds.core.record import Entry
from wmds.core.vclock import EMPTY, VersionVector
from wmds.services import ontology
from wmds.services.store import ChangeStream, TopicStore, WorldStore

TOPIC: Final = "annotations"
PREFIX: Final = "/annotations"
KINDS: Final = ("cell", "region")
LABELS: Final = ("hazard", "blocked", "text")
TEXT_MAX: Final = 1000
AUTHOR_MAX: Final = 64
ID_MAX: Final = 64
CELL_MAX: Final = 1 << 20  # largest |cell index| accepted

_ID = re.compile(r"[A-Za-z0-9._:@+=~-]+")


class AnnotationError(ValueError):
    """An annotation is invalid (the message names the field)."""


@dataclass(frozen=True, slots=True)
class Annotation:
    """A label on cells (x0, y0)..(x1, y1), inclusive."""

    id: str
    kind: str
    x0: int
    y0: int
    x1: int
    y1: int
    label: str
    text: str = ""
    author: str = ""

    def __post_init__(self) -> None:
        check_id(self.id)
        if self.kind not in KINDS:
            raise AnnotationError(f"kind must be one of {', '.join(KINDS)}, got {self.kind!r}")
        for name in ("x0", "y0", "x1", "y1"):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or abs(value) > CELL_MAX:
                raise AnnotationError(f"{name} must be a cell index (integer), got {value!r}")
        if self.x0 > self.x1 or self.y0 > self.y1:
            raise AnnotationError("x0 <= x1 and y0 <= y1 must hold (corners are inclusive)")
        if self.kind == "cell" and (self.x0, self.y0) != (self.x1, self.y1):
            raise AnnotationError("a cell annotation has x0 == x1 and y0 == y1")
        if self.label not in LABELS:
            raise AnnotationError(f"label must be one of {', '.join(LABELS)}, got {self.label!r}")
        if not isinstance(self.text, str) or len(self.text) > TEXT_MAX:
            raise AnnotationError(f"text must be a string of at most {TEXT_MAX} characters")
        if self.label == "text" and not self.text.strip():
            raise AnnotationError("a text annotation needs a non-empty text")
        if not isinstance(self.author, str) or len(self.author) > AUTHOR_MAX:
            raise AnnotationError(f"author must be a string of at most {AUTHOR_MAX} characters")

    @property
    def key(self) -> str:
        return f"{PREFIX}/{self.id}"

    def contains(self, gx: int, gy: int) -> bool:
        return self.x0 <= gx <= self.x1 and self.y0 <= gy <= self.y1

    def to_value(self) -> Value:
        return {
            "kind": self.kind,
            "x0": self.x0,
            "y0": self.y0,
            "x1": self.x1,
            "y1": self.y1,
            "label": self.label,
            "text": self.text,
            "author": self.author,
        }

    @classmethod
    def from_value(cls, annotation_id: str, value: object) -> Annotation:
        if not isinstance(value, dict):
            raise AnnotationError("an annotation must be a JSON object")
        names = ("kind", "x0", "y0", "x1", "y1", "label", "text", "author")
        missing = [name for name in names if name not in value]
        if missing:
            raise AnnotationError(f"annotation {annotation_id} lacks {', '.join(missing)}")
        return cls(annotation_id, **{name: value[name] for name in names})


def check_id(annotation_id: object) -> str:
    if (
        not isinstance(annotation_id, str)
        or not 1 <= len(annotation_id) <= ID_MAX
        or not _ID.fullmatch(annotation_id)
    ):
        raise AnnotationError(
            f"annotation id must be 1..{ID_MAX} letters, digits or ._:@+=~-, got {annotation_id!r}"
        )
    return annotation_id


def new_id() -> str:
    return secrets.token_hex(8)


def id_of(key: str) -> str | None:
    """The annotation id of a ``/annotations/<id>`` key, None for any other key."""
    head, _, tail = key.rpartition("/")
    return tail if head == PREFIX and _ID.fullmatch(tail) else None


@dataclass(frozen=True, slots=True)
class AnnotationVersions:
    """Every version held of one annotation id, the deterministic winner first; `context`
    is what this read saw (hand it to `put` or `remove` to change what was shown)."""

    id: str
    versions: tuple[Annotation, ...]
    context: VersionVector = field(default=EMPTY, compare=False, repr=False)

    @property
    def winner(self) -> Annotation:
        return self.versions[0]

    @property
    def conflict(self) -> bool:
        return len(self.versions) > 1


@dataclass(frozen=True, slots=True)
class AnnotationChange:
    """An annotation id changed: its versions now (empty when removed)."""

    id: str
    versions: tuple[Annotation, ...]
    local: bool

    @property
    def removed(self) -> bool:
        return not self.versions


class AnnotationService:
    """Add, remove, list and watch annotations on the local store."""

    def __init__(self, store: WorldStore | TopicStore, *, author: str | None = None) -> None:
        if hasattr(store, "put"):
            self._topic: TopicStore = store  # type: ignore[assignment]
            default_author = ""
        else:
            world: Any = store
            world.subscribe(TOPIC)
            self._topic = world.topic(TOPIC)
            default_author = world.name or world.node_id
        self.author = default_author if author is None else author
        self.malformed = 0  # versions skipped because they are not valid annotations

    def add_cell(
        self, x: int, y: int, label: str, text: str = "", *, annotation_id: str | None = None
    ) -> Annotation:
        return self.put(Annotation(annotation_id or new_id(), "cell", x, y, x, y, label, text))

    def add_region(
        self,
        x0: int,
        y0: int,
        x1: int,
        y1: int,
        label: str,
        text: str = "",
        *,
        annotation_id: str | None = None,
    ) -> Annotation:
        """A region between two corner cells (given in any order)."""
        xs, ys = sorted((x0, x1)), sorted((y0, y1))
        return self.put(
            Annotation(annotation_id or new_id(), "region", xs[0], ys[0], xs[1], ys[1], label, text)
        )

    def put(self, annotation: Annotation, *, context: VersionVector | None = None) -> Annotation:
        """Write `annotation`: an add, or an edit superseding the versions of its id that were
        read (`context`, an `AnnotationVersions.context`; without one, as held now). An edit
        made meanwhile stays as a sibling. An empty author is filled with this service's."""
        if not annotation.author:
            annotation = _with(annotation, author=self.author)
        value = annotation.to_value()
        ontology.check(self._topic.name, annotation.key, value)
        if context is None:
            entry = self._topic.get(annotation.key)
            context = entry.context if entry is not None else EMPTY
        self._topic.put(annotation.key, value, context)
        return annotation

    def remove(self, annotation_id: str, *, context: VersionVector | None = None) -> bool:
        """Delete the versions of an annotation that were read (`context`; without one, as
        held now); False if it was not held. An edit made meanwhile stays."""
        key = f"{PREFIX}/{check_id(annotation_id)}"
        entry = self._topic.get(key)
        if entry is None or entry.deleted:
            return False
        self._topic.delete(key, entry.context if context is None else context)
        return True

    def get(self, annotation_id: str) -> AnnotationVersions | None:
        entry = self._topic.get(f"{PREFIX}/{check_id(annotation_id)}")
        versions = self._versions(annotation_id, entry)
        if not versions:
            return None
        assert entry is not None
        return AnnotationVersions(annotation_id, versions, entry.context)

    def entries(self) -> list[AnnotationVersions]:
        """Every annotation id held, each with all its versions, sorted by id."""
        result = []
        for key in self._topic.keys(PREFIX):
            annotation_id = id_of(key)
            if annotation_id is None:
                continue
            entry = self._topic.get(key)
            versions = self._versions(annotation_id, entry)
            if versions and entry is not None:
                result.append(AnnotationVersions(annotation_id, versions, entry.context))
        return sorted(result, key=lambda e: e.id)

    def list(self) -> list[Annotation]:
        """Every version of every annotation (concurrent siblings included)."""
        return [version for entry in self.entries() for version in entry.versions]

    def at(self, gx: int, gy: int) -> list[Annotation]:
        """The annotations (every version) covering cell (gx, gy)."""
        return [a for a in self.list() if a.contains(gx, gy)]

    def watch(self) -> AnnotationWatch:
        """Changes of annotations from now on, as an async iterator (close it when done)."""
        return AnnotationWatch(self, self._topic.watch(PREFIX))

    def change_of(self, event: KeyChanged) -> AnnotationChange | None:
        annotation_id = id_of(event.key)
        if annotation_id is None:
            return None
        return AnnotationChange(
            annotation_id, self._versions(annotation_id, event.entry), event.local
        )

    def _versions(self, annotation_id: str, entry: Entry | None) -> tuple[Annotation, ...]:
        if entry is None:
            return ()
        versions = []
        for record in entry.versions:
            if record.value is None:
                continue
            try:
                versions.append(Annotation.from_value(annotation_id, record.value))
            except AnnotationError:
                self.malformed += 1
        return tuple(versions)


class AnnotationWatch:
    """``async for change in service.watch()``: `AnnotationChange`s until closed."""

    def __init__(self, service: AnnotationService, changes: ChangeStream) -> None:
        self._service = service
        self._changes = changes

    def __aiter__(self) -> AsyncIterator[AnnotationChange]:
        return self

    async def __anext__(self) -> AnnotationChange:
        while True:
            event = await self._changes.__anext__()
            change = self._service.change_of(event)
            if change is not None:
                return change

    def close(self) -> None:
        self._changes.close()

    async def __aenter__(self) -> AnnotationWatch:
        return self

    async def __aexit__(self, *exc: object) -> None:
        self.close()


def _with(annotation: Annotation, **changes: Any) -> Annotation:
    fields = {**annotation.to_value(), **changes}
    return Annotation(annotation.id, **fields)
