"""Log-odds occupancy mapping: inverse sensor model, clamping, growth, changed tiles."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from wm_robots.lidar import LidarSpec, simulate_scan
from wm_robots.mapping import UNKNOWN, LogOddsParams, OccupancyMap
from wm_robots.world import load_world, world_from_dict
from wmds.services.grid import GridMeta, OccupancyGrid, tiles_where

P = LogOddsParams()
RES = 0.1


def sigmoid_pct(logodds: float) -> int:
    return round(100.0 / (1.0 + math.exp(-logodds)))


def beam_map(**kw: object) -> OccupancyMap:
    return OccupancyMap(resolution=RES, width=64, height=64, tile_size=16, **kw)  # type: ignore[arg-type]


def test_one_beam_clears_cells_and_marks_the_hit() -> None:
    m = beam_map()
    m.integrate_scan((1.05, 1.05, 0.0), [1.0], [0.0], max_range=5.0)  # hit at x = 2.05
    row = m.logodds[10]
    assert row[10:20].tolist() == pytest.approx([P.l_free] * 10)
    assert row[20] == pytest.approx(P.l_occ)
    assert not m.known[10, 21:].any() and not m.known[10, :10].any()
    assert not m.known[9].any() and not m.known[11].any()
    occ = m.to_occupancy()
    assert occ.dtype == np.int8
    assert occ[10, 15] == sigmoid_pct(P.l_free) == 40
    assert occ[10, 20] == sigmoid_pct(P.l_occ) == 70
    assert occ[10, 30] == -1 and occ[30, 30] == -1


def test_repeated_scans_clamp() -> None:
    m = beam_map()
    for _ in range(30):
        m.integrate_scan((1.05, 1.05, 0.0), [1.0], [0.0], max_range=5.0)
    assert m.logodds[10, 15] == pytest.approx(P.l_min)
    assert m.logodds[10, 20] == pytest.approx(P.l_max)
    assert m.to_occupancy()[10, 20] == sigmoid_pct(P.l_max)
    assert m.occupied_mask()[10, 20] and m.free_mask()[10, 15]
    assert not m.occupied_mask()[10, 15] and not m.free_mask()[10, 20]


def test_one_update_per_cell_per_scan_and_hits_win() -> None:
    m = beam_map()
    # many nearly parallel beams through the same cells: still one free update each
    angles = np.linspace(-0.01, 0.01, 25)
    m.integrate_scan((1.05, 1.05, 0.0), np.full(25, 2.0), angles, max_range=5.0)
    assert m.logodds[10, 12] == pytest.approx(P.l_free)
    # a beam ending in a cell another beam crosses: the cell counts as hit
    m2 = beam_map()
    m2.integrate_scan((1.05, 1.05, 0.0), [1.0, 3.0], [0.0, 0.0], max_range=5.0)
    assert m2.logodds[10, 20] == pytest.approx(P.l_occ)
    assert m2.logodds[10, 40] == pytest.approx(P.l_occ)  # x = 4.05
    assert m2.logodds[10, 30] == pytest.approx(P.l_free)


def test_no_return_beams() -> None:
    m = beam_map()
    m.integrate_scan((1.05, 1.05, 0.0), [5.0, np.inf], [0.0, math.pi / 2], max_range=2.0)
    assert m.logodds[10, 10:31] == pytest.approx(P.l_free)  # up to x = 3.05
    assert not m.known[10, 31:].any()
    assert m.known[10:31, 10].all() and not (m.logodds > 0).any()
    off = beam_map(params=LogOddsParams(free_on_no_return=False))
    off.integrate_scan((1.05, 1.05, 0.0), [5.0], [0.0], max_range=2.0)
    assert not off.known.any()
    with pytest.raises(ValueError):
        LogOddsParams(l_free=0.5)


def test_map_grows_by_whole_tiles_and_keeps_cells() -> None:
    m = OccupancyMap(resolution=RES, width=32, height=32, origin_x=0.0, origin_y=0.0, tile_size=16)
    m.integrate_scan((1.05, 1.05, 0.0), [1.0], [0.0], max_range=5.0)
    before = m.to_occupancy()
    value_at = int(before[10, 20])
    m.take_changed_tiles()
    # a beam to the south-west, out of the map
    m.integrate_scan((1.05, 1.05, 0.0), [3.0], [math.radians(225)], max_range=5.0)
    assert m.generation == 1
    assert (m.origin_x, m.origin_y) == pytest.approx((-1.6, -1.6))  # end at -1.07: one tile
    assert m.width % 16 == 0 and m.height % 16 == 0
    assert m.width == 32 + 16 and m.height == 32 + 16
    gx, gy = m.world_to_grid(2.05, 1.05)
    assert (gx, gy) == (20 + 16, 10 + 16)
    assert int(m.to_occupancy()[gy, gx]) == value_at
    hx, hy = m.world_to_grid(1.05 + 3 * math.cos(math.radians(225)), 1.05 - 3 * math.sqrt(0.5))
    assert m.logodds[hy, hx] == pytest.approx(P.l_occ)
    # after growth every tile holding a known cell is reported (the layout moved)
    meta = GridMeta(**m.meta())  # the grid service accepts the geometry
    assert m.take_changed_tiles() == set(tiles_where(meta, m.known))
    # growth to the north-east keeps the origin
    m.integrate_scan((1.05, 1.05, 0.0), [7.0], [0.3], max_range=8.0)
    assert m.generation == 2 and (m.origin_x, m.origin_y) == pytest.approx((-1.6, -1.6))
    assert m.width * RES - 1.6 > 1.05 + 7.0 * math.cos(0.3)


def test_changed_tiles_since_last_call() -> None:
    m = OccupancyMap(resolution=RES, width=64, height=64, tile_size=16)
    m.integrate_scan((0.5, 0.5, 0.0), [2.0], [0.0], max_range=5.0)  # x 0.5..2.5, row 5
    assert m.take_changed_tiles() == {(0, 0), (1, 0)}
    assert m.take_changed_tiles() == set()
    for _ in range(20):  # saturate
        m.integrate_scan((0.5, 0.5, 0.0), [2.0], [0.0], max_range=5.0)
    m.take_changed_tiles()
    m.integrate_scan((0.5, 0.5, 0.0), [2.0], [0.0], max_range=5.0)
    assert m.take_changed_tiles() == set()  # clamped: nothing changed
    m.integrate_scan((0.5, 0.5, 0.0), [3.0], [math.pi / 2], max_range=5.0)  # column 5, y to 3.5
    assert m.take_changed_tiles() == {(0, 0), (0, 1), (0, 2)}


@settings(max_examples=40)
@given(
    st.lists(
        st.tuples(st.floats(3.2, 9.6), st.floats(3.2, 9.6), st.floats(-4, 4), st.floats(0.1, 4)),
        min_size=1,
        max_size=5,
    )
)
def test_changed_tiles_are_exactly_the_tiles_whose_cells_changed(
    scans: list[tuple[float, float, float, float]],
) -> None:
    m = OccupancyMap(resolution=RES, width=128, height=128, tile_size=16)
    meta = GridMeta(**m.meta())
    angles = np.linspace(-math.pi, math.pi, 24, endpoint=False)
    for x, y, th, r in scans:
        before = m.to_occupancy()
        m.integrate_scan((x, y, th), np.full(24, r), angles, max_range=3.0)
        assert m.generation == 0
        assert m.take_changed_tiles() == set(tiles_where(meta, before != m.to_occupancy()))


def test_mapping_a_room_matches_ground_truth() -> None:
    world = world_from_dict(
        {"bounds": [0, 0, 6, 4], "walls": [[0, 0, 6, 0], [6, 0, 6, 4], [6, 4, 0, 4], [0, 4, 0, 0]],
         "boxes": [[2.5, 1.5, 3.5, 2.5]]}
    )  # fmt: skip
    res = 0.05
    m = OccupancyMap.centred(3.0, 2.0, size=3.0, resolution=res, tile_size=32)
    spec = LidarSpec(n_beams=360, max_range=8.0, range_sigma=0.005)
    rng = np.random.default_rng(3)
    for pose in [(1.0, 1.0, 0.0), (5.0, 1.0, 1.0), (5.0, 3.0, 2.0), (1.0, 3.0, -2.0)] * 3:
        scan = simulate_scan(world, pose, spec, rng)
        m.integrate_scan(pose, scan.ranges, scan.angles, scan.max_range)
    truth = world.rasterize(res, origin=m.origin, shape=(m.height, m.width))
    occ, free = m.occupied_mask(), m.free_mask()
    assert occ.sum() > 300 and free.sum() > 5000
    assert (free & truth).sum() < 0.02 * truth.sum()  # only grazing beams at corners
    assert (occ & truth).sum() >= 0.97 * occ.sum()  # occupied cells are real walls
    # walls lie mid-cell (half-cell origin offset): the wall cells observed are found occupied
    seen = truth & m.known
    assert seen.sum() > 400
    assert (occ & seen).sum() >= 0.9 * seen.sum()
    iou = (occ & truth).sum() / (occ | seen).sum()
    assert iou > 0.9
    # the box's inside is never observed
    bx, by = m.world_to_grid(3.0, 2.0)
    assert not m.known[by, bx]


def test_export_is_a_grid_service_grid() -> None:
    world = load_world()
    m = OccupancyMap.centred(1.5, 9.5)
    tile_m = 64 * 0.05  # origin: a multiple of a tile, less half a cell
    assert (m.origin_x + 0.025) / tile_m == pytest.approx(round((m.origin_x + 0.025) / tile_m))
    spec = LidarSpec()
    scan = simulate_scan(world, world.spawn["mapper"], spec, np.random.default_rng(0))
    m.integrate_scan(world.spawn["mapper"], scan.ranges, scan.angles, scan.max_range)
    grid = OccupancyGrid(GridMeta(**m.meta()), m.to_occupancy())
    assert grid.cell_at(1.5, 9.5) is not None and grid.cell_at(1.5, 9.5) < 50
    assert grid.cell_at(0.0, 9.5) > 50  # the west wall, in the middle of its cell
    tx, ty = next(iter(m.take_changed_tiles()))
    np.testing.assert_array_equal(grid.tile(tx, ty), m.to_occupancy()[m.tile_slices(tx, ty)])


# ------------------------------------------------------- hit-aware free space, hit association
def test_free_margin_stops_clearing_before_the_hit() -> None:
    m = beam_map(params=LogOddsParams(free_margin_cells=2.0))
    m.integrate_scan((1.05, 1.05, 0.0), [1.0], [0.0], max_range=5.0)  # hit at x = 2.05
    row = m.to_occupancy()[10]
    assert row[20] == sigmoid_pct(P.l_occ)  # the hit cell
    assert row[19] == UNKNOWN  # samples stop 0.2 m before the hit: x < 1.85
    assert row[18] == sigmoid_pct(P.l_free)


def test_grazing_beams_do_not_clear_the_wall_they_skim() -> None:
    """A wall along y = 1.0 (mid-cell with the half-cell origin) seen at shallow angles: the
    plain model carves wall cells free with the beams that skim it; the grazing margin does
    not, and it keeps the cells near perpendicular hits cleared as before."""
    world = world_from_dict({"bounds": [0, 0, 8, 2], "walls": [[0, 1.0, 8, 1.0]]})
    spec = LidarSpec(n_beams=720, max_range=8.0, range_sigma=0.0)
    pose = (0.5, 1.3, 0.0)
    scan = simulate_scan(world, pose, spec)
    cleared: dict[str, list[float]] = {}
    for name, params in {
        "plain": LogOddsParams(),
        "margin": LogOddsParams(free_margin_cells=1.0, grazing_cells=1.5),
    }.items():
        m = OccupancyMap.centred(4.0, 1.0, size=8.0, resolution=0.05, tile_size=32, params=params)
        m.integrate_scan(pose, scan.ranges, scan.angles, scan.max_range)
        truth = world.rasterize(0.05, origin=m.origin, shape=(m.height, m.width))
        bad = np.argwhere(truth & m.known & (m.logodds < 0))
        cleared[name] = [m.grid_to_world(int(gx), int(gy))[0] for gy, gx in bad]
    assert len(cleared["plain"]) > 30  # skimming beams clear wall cells from x = 2 m on
    assert min(cleared["plain"]) < 2.5
    # with the margin only beams under about 3 degrees of incidence (x > 6.5 m here) still do
    assert len(cleared["margin"]) < len(cleared["plain"]) / 4
    assert all(x > 6.5 for x in cleared["margin"])


def test_incidence_margin_is_capped_and_neutral_by_default() -> None:
    m = beam_map()
    hit = np.array([True, True, True])
    ex, ey = np.array([2.0, 2.1, 2.2]), np.array([1.0, 1.002, 1.004])  # a nearly parallel wall
    a = np.zeros(3)
    assert np.all(m._free_margins(hit, np.ones(3), ex, ey, a, np.cos(a), np.sin(a)) == 0.0)
    g = beam_map(params=LogOddsParams(grazing_cells=1.0, max_free_margin_m=0.4))
    a = np.radians([0.0, 1.0, 2.0])
    margins = g._free_margins(hit, np.ones(3), ex, ey, a, np.cos(a), np.sin(a))
    assert np.all(margins <= 0.4 + 1e-12) and margins.max() == pytest.approx(0.4)


def test_stray_hit_next_to_a_confident_wall_is_credited_to_the_wall() -> None:
    params = LogOddsParams(snap_logodds=1.5, free_margin_cells=1.0)
    m = beam_map(params=params)
    for _ in range(3):
        m.integrate_scan((1.05, 1.05, 0.0), [1.0], [0.0], max_range=5.0)  # wall cell x = 20
    assert m.logodds[10, 20] >= 1.5
    m.integrate_scan((1.05, 1.05, 0.0), [1.1], [0.0], max_range=5.0)  # a stray hit behind it
    assert not m.known[10, 21]
    assert m.logodds[10, 20] == pytest.approx(min(P.l_max, 4 * P.l_occ))
    m.integrate_scan((1.05, 1.05, 0.0), [0.9], [0.0], max_range=5.0)  # and one in front
    assert m.logodds[10, 19] < 0  # crossed by earlier beams, not marked occupied
    plain = beam_map()
    for r in (1.0, 1.0, 1.0, 1.1):
        plain.integrate_scan((1.05, 1.05, 0.0), [r], [0.0], max_range=5.0)
    assert plain.logodds[10, 21] == pytest.approx(P.l_occ)  # without association: a new cell


def test_hit_aware_model_maps_a_room_with_thin_walls() -> None:
    world = world_from_dict(
        {"bounds": [0, 0, 6, 4], "walls": [[0, 0, 6, 0], [6, 0, 6, 4], [6, 4, 0, 4], [0, 4, 0, 0]],
         "boxes": [[2.5, 1.5, 3.5, 2.5]]}
    )  # fmt: skip
    params = LogOddsParams(l_free=-0.4, free_margin_cells=1.0, grazing_cells=1.5,
                           snap_logodds=1.5)  # fmt: skip
    m = OccupancyMap.centred(3.0, 2.0, size=3.0, resolution=0.05, tile_size=32, params=params)
    spec = LidarSpec(n_beams=360, max_range=8.0, range_sigma=0.01)
    rng = np.random.default_rng(5)
    for pose in [(1.0, 1.0, 0.0), (5.0, 1.0, 1.0), (5.0, 3.0, 2.0), (1.0, 3.0, -2.0)] * 5:
        scan = simulate_scan(world, pose, spec, rng)
        m.integrate_scan(pose, scan.ranges, scan.angles, scan.max_range)
    truth = world.rasterize(0.05, origin=m.origin, shape=(m.height, m.width))
    occ, seen = m.occupied_mask(), truth & m.known
    assert (occ & ~truth).sum() <= 0.01 * occ.sum()  # no wall grown a cell thicker
    assert (occ & seen).sum() / (occ | seen).sum() > 0.95
