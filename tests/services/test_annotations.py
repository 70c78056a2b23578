"""Tests of `wmds.services.annotations`: validation, add / remove / list / watch on a real node,
and siblings from concurrent writers listed on every node."""

from __future__ import annotations

import asyncio
from pathlib import Path
from typing import Any

import pytest

from tests.aio.conftest import MakeNode, Net, node_config, random_port
from tests.helpers import eventually
from wmds.aio import Node
from wmds.services.annotations import (
    Annotation,
    AnnotationError,
    AnnotationService,
    id_of,
)

ANNOTATIONS = frozenset({"annotations"})


def test_annotation_values_round_trip() -> None:
    region = Annotation("a1", "region", 2, 3, 10, 4, "blocked", "rubble", "analyst")
    assert region.key == "/annotations/a1"
    assert region.to_value() == {
        "kind": "region",
        "x0": 2,
        "y0": 3,
        "x1": 10,
        "y1": 4,
        "label": "blocked",
        "text": "rubble",
        "author": "analyst",
    }
    assert Annotation.from_value("a1", region.to_value()) == region
    assert region.contains(2, 4) and region.contains(10, 3) and not region.contains(11, 3)
    assert id_of("/annotations/a1") == "a1"
    assert id_of("/annotations/a1/x") is None and id_of("/other/a1") is None


@pytest.mark.parametrize(
    ("fields", "match"),
    [
        ({"kind": "circle"}, "kind"),
        ({"label": "danger"}, "label"),
        ({"x0": 5, "x1": 4}, "x0 <= x1"),
        ({"x0": 1.5}, "x0"),
        ({"y1": True}, "y1"),
        ({"kind": "cell", "x1": 3}, "cell annotation"),
        ({"label": "text", "text": " "}, "non-empty text"),
        ({"text": "x" * 1001}, "text"),
        ({"author": 7}, "author"),
    ],
)
def test_bad_annotations_name_the_field(fields: dict[str, Any], match: str) -> None:
    value = {**Annotation("a", "region", 0, 0, 2, 2, "hazard").to_value(), **fields}
    with pytest.raises(AnnotationError, match=match):
        Annotation.from_value("a", value)


def test_bad_ids_and_incomplete_values() -> None:
    with pytest.raises(AnnotationError, match="id"):
        Annotation("a/b", "cell", 0, 0, 0, 0, "hazard")
    with pytest.raises(AnnotationError, match="lacks author"):
        Annotation.from_value(
            "a", {k: 0 for k in ("kind", "x0", "y0", "x1", "y1", "label")} | {"text": ""}
        )
    with pytest.raises(AnnotationError, match="JSON object"):
        Annotation.from_value("a", None)


async def test_add_list_remove_and_watch(make_node: MakeNode) -> None:
    node = await make_node("analyst", topics=ANNOTATIONS)
    service = AnnotationService(node)
    assert service.author == "analyst"
    async with service.watch() as changes:
        cell = service.add_cell(4, 5, "hazard", "wire")
        region = service.add_region(9, 8, 1, 2, "blocked", annotation_id="door-3")
        assert (region.x0, region.y0, region.x1, region.y1) == (1, 2, 9, 8)
        assert region.author == "analyst" and cell.kind == "cell"
        assert service.list() == sorted([cell, region], key=lambda a: a.id)
        assert service.at(4, 5) == sorted([cell, region], key=lambda a: a.id)
        first = await asyncio.wait_for(anext(changes), 1.0)
        assert first.id == cell.id and first.versions == (cell,) and first.local
        second = await asyncio.wait_for(anext(changes), 1.0)
        assert second.id == "door-3" and not second.removed
        assert service.remove("door-3")
        assert not service.remove("door-3") and not service.remove("never")
        gone = await asyncio.wait_for(anext(changes), 1.0)
        assert gone.id == "door-3" and gone.removed
    assert service.list() == [cell]
    assert service.get("door-3") is None
    versions = service.get(cell.id)
    assert versions is not None and versions.winner == cell and not versions.conflict
    text = service.add_cell(0, 0, "text", "meet here")
    assert service.get(text.id) is not None
    with pytest.raises(AnnotationError, match="non-empty text"):
        service.add_cell(1, 1, "text")


async def test_malformed_versions_are_skipped_and_counted(make_node: MakeNode) -> None:
    node = await make_node("analyst", topics=ANNOTATIONS)
    node.topic("annotations").put("/annotations/bad", {"kind": "blob"})
    node.topic("annotations").put("/annotations/x/y", {"kind": "blob"})
    service = AnnotationService(node.topic("annotations"), author="me")
    good = service.add_cell(1, 1, "hazard")
    assert good.author == "me"
    assert service.list() == [good]
    assert service.malformed == 1


async def test_concurrent_writers_keep_every_sibling(
    make_node: MakeNode, tmp_path: Path, net: Net
) -> None:
    analyst = await make_node("analyst", topics=ANNOTATIONS)
    AnnotationService(analyst).add_cell(3, 3, "hazard", "ied?", annotation_id="poi-7")
    # The commander edits the same annotation while cut off (its own private network) ...
    apart_net = Net(f"239.254.{net.port % 250}.9", random_port())
    data_dir = tmp_path / "commander"
    apart = Node(node_config(apart_net, data_dir, "commander", topics=ANNOTATIONS))
    async with apart:
        AnnotationService(apart).add_region(2, 2, 4, 4, "blocked", "cordon", annotation_id="poi-7")
    # ... then rejoins the team: both versions are kept and listed on both nodes.
    commander = await make_node("commander", topics=ANNOTATIONS, data_dir=data_dir)
    services = [AnnotationService(analyst), AnnotationService(commander)]

    def both_listed() -> bool:
        return all(len(s.list()) == 2 for s in services)

    await eventually(both_listed, timeout=10.0, what="both siblings on both nodes")
    for service in services:
        versions = service.get("poi-7")
        assert versions is not None and versions.conflict
        assert {(a.author, a.label) for a in versions.versions} == {
            ("analyst", "hazard"),
            ("commander", "blocked"),
        }
    assert services[0].list() == services[1].list()  # the same winner first everywhere

    # An edit made after seeing both supersedes them: one version everywhere.
    merged = services[0].put(
        Annotation("poi-7", "region", 2, 2, 4, 4, "hazard", "ied, cordoned", "analyst")
    )
    await eventually(
        lambda: all(s.list() == [merged] for s in services),
        timeout=10.0,
        what="the resolving edit everywhere",
    )
