"""A node's data directory is private: the directory 0700, every file in it 0600, whatever
the umask, and a directory left open to other users is repaired at start with one warning."""

from __future__ import annotations

import os
import stat
from collections.abc import Iterator
from pathlib import Path

import pytest

import wmds.aio.node as node_module
from tests.aio.conftest import MakeNode
from tests.aio.test_nonce_safety import recorded


def mode(path: Path) -> int:
    return stat.S_IMODE(path.stat().st_mode)


def modes(data: Path) -> dict[str, int]:
    return {path.name: mode(path) for path in data.iterdir()}


@pytest.fixture
def open_umask() -> Iterator[None]:
    """The usual umask (022): what the node creates would be readable by all."""
    old = os.umask(0o022)
    try:
        yield
    finally:
        os.umask(old)


def warnings_of(caplog: pytest.LogCaptureFixture) -> list[str]:
    return [r.getMessage() for r in caplog.records if r.levelname == "WARNING"]


async def test_a_fresh_node_keeps_its_files_private(
    make_node: MakeNode, tmp_path: Path, open_umask: None, caplog: pytest.LogCaptureFixture
) -> None:
    data = tmp_path / "parent" / "a"
    node = await make_node("alpha", data_dir=data, sealer=recorded([]))
    for i in range(20):
        node.topic("pois").put(f"/p{i}", {"i": i})
    assert mode(data) == 0o700
    files = modes(data)
    assert "node.db" in files and set(files.values()) == {0o600}, files
    await node.stop()
    assert mode(data) == 0o700 and set(modes(data).values()) == {0o600}
    assert not any("made" in w for w in warnings_of(caplog))  # nothing needed repairing


async def test_a_data_dir_open_to_others_is_repaired_at_start_with_one_warning(
    make_node: MakeNode, tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    data = tmp_path / "a"
    first = await make_node("alpha", data_dir=data)
    await first.stop()
    (data / "node.json").write_text("{}\n")
    (data / "seal.counter").write_text("5\n")
    for path in data.iterdir():
        path.chmod(0o644)
    outside = tmp_path / "outside"
    outside.write_text("someone else's")
    outside.chmod(0o644)
    os.symlink(outside, data / "link")  # links are not followed
    data.chmod(0o755)
    caplog.set_level("WARNING", logger="wmds.aio")
    node = await make_node("alpha", data_dir=data)
    assert node.node_id == first.node_id
    (line,) = [w for w in warnings_of(caplog) if "made" in w]
    assert line == (
        f"data dir {data} was 0755: made 0700; node.db was 0644: made 0600;"
        " node.json was 0644: made 0600; seal.counter was 0644: made 0600"
    )
    assert mode(data) == 0o700
    files = {n: m for n, m in modes(data).items() if n != "link"}
    assert {"node.db", "node.json"} <= files.keys() and set(files.values()) == {0o600}
    assert mode(outside) == 0o644  # not touched through the link


async def test_permissions_that_cannot_be_fixed_are_said(
    make_node: MakeNode,
    tmp_path: Path,
    caplog: pytest.LogCaptureFixture,
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    data = tmp_path / "a"
    data.mkdir(mode=0o700)
    (data / "theirs").write_text("x")
    (data / "theirs").chmod(0o644)
    (data / "fat").write_text("x")
    (data / "fat").chmod(0o644)
    chmod = os.chmod

    def refusing(path: Path, wanted: int) -> None:
        if Path(path).name == "theirs":
            raise PermissionError(1, "Operation not permitted")
        if Path(path).name != "fat":  # a file system without Unix permissions ignores it
            chmod(path, wanted)

    monkeypatch.setattr(node_module.os, "chmod", refusing)
    caplog.set_level("WARNING", logger="wmds.aio")
    await make_node("alpha", data_dir=data)
    (line,) = [w for w in warnings_of(caplog) if "other users may read it" in w]
    assert line == (
        "fat stays 0644 (its file system keeps no Unix permissions?): other users may read"
        " it; theirs is 0644 and cannot be made 0600 (Operation not permitted): other users"
        " may read it"
    )
