"""A snapshot whose JPEG claims more pixels than the console decodes (a decompression bomb,
or a camera misconfigured): the viewer and the object editor say "image too large" instead
of failing. In-memory store (tests/console/fakes.py), the real console driven by keys."""

from __future__ import annotations

from tests.console.fakes import FakeStore, team_content
from tests.console.test_app import SIZE
from tests.services.test_snapshots import jpeg_claiming
from wm_console.app import ConsoleApp
from wm_console.roles import CommanderScreen
from wm_console.screens.objects import ObjectEditor
from wm_console.screens.snapshot import SnapshotViewer
from wm_console.services import ConsoleSession
from wm_console.widgets.image import ImageView, decode_jpeg
from wmds.services import ontology as o
from wmds.services.world import WorldModel


def test_decode_jpeg_names_why_there_is_no_image() -> None:
    bomb = decode_jpeg(jpeg_claiming(14000, 14000))
    assert bomb.image is None and bomb.problem.startswith("image too large")
    big = decode_jpeg(jpeg_claiming(5000, 5000))
    assert big.image is None and "5000x5000 pixels" in big.problem
    assert decode_jpeg(b"not a jpeg").problem == "the image cannot be read (not a JPEG)"
    assert decode_jpeg(None).image is None and decode_jpeg(None).problem == ""


async def test_the_viewer_and_editor_say_image_too_large() -> None:
    store = FakeStore("cmdr-0001", "commander", "commander")
    ids = team_content(store)
    world = WorldModel(store)
    key = o.snapshot_key(ids["shot"])
    shot = world.read(o.SNAPSHOTS, key, o.SnapshotValue)
    assert shot is not None
    world.put(o.SNAPSHOTS, key, shot.model_copy(update={"jpeg": jpeg_claiming(14000, 14000)}))
    world.assume_command("commander")
    app = ConsoleApp(ConsoleSession(store, None, role="commander"))
    async with app.run_test(size=SIZE) as pilot:
        await pilot.pause()
        assert isinstance(app.screen, CommanderScreen)
        await pilot.press("2", "v")
        assert isinstance(app.screen, SnapshotViewer)
        shown = str(app.screen.query_one(ImageView).render())
        assert shown.startswith("image too large: more pixels than pillow opens")
        await pilot.press("m")  # mark it: the editor opens, without the image, and says why
        assert isinstance(app.screen, ObjectEditor)
        assert str(app.screen.query_one(ImageView).render()).startswith("image too large")
