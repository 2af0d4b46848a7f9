"""Terrain: deterministic worlds, segment proportions, obstacle ranges, margins, spawns, planning tiles."""

import dataclasses

import numpy as np
import pytest

from fdm_jax.terrain import (
    SEGMENTS,
    WORLD_NAMES,
    CurriculumTerrain,
    ObstacleRanges,
    SpawnConfig,
    WorldConfig,
    build_nav_world,
    build_world,
    curriculum_spawns,
    sample_spawns,
    train_segment_map,
)
from fdm_jax.terrain import tiles as T
from fdm_jax.terrain.worlds import BORDER_LABEL

# Small worlds at a coarse grid keep every test well under a second.
SMALL = WorldConfig(resolution_m=0.1, train_size_m=20.0, test_size_m=12.0, border_m=3.0, nav_tiles_per_side=3,
                    spawn=SpawnConfig(edge_margin_m=3.0), curriculum=CurriculumTerrain(levels=4))
RANGES = ObstacleRanges()


@pytest.fixture(scope="module")
def worlds():
    return {name: build_world(name, 7, SMALL) for name in WORLD_NAMES}


def _cells(world, xy):
    cols = np.rint((xy[:, 0] - world.origin[0]) / world.resolution).astype(int)
    rows = np.rint((xy[:, 1] - world.origin[1]) / world.resolution).astype(int)
    return rows, cols


# --- determinism --------------------------------------------------------------------------------------

@pytest.mark.parametrize("name", WORLD_NAMES)
def test_same_seed_gives_identical_world(worlds, name):
    again = build_world(name, 7, SMALL)
    np.testing.assert_array_equal(again.heights, worlds[name].heights)
    np.testing.assert_array_equal(again.traversable, worlds[name].traversable)
    assert again.origin == worlds[name].origin


@pytest.mark.parametrize("name", [n for n in WORLD_NAMES if n != "plane"])
def test_different_seed_gives_different_world(worlds, name):
    assert not np.array_equal(build_world(name, 8, SMALL).heights, worlds[name].heights)


def test_plane_is_flat_and_all_traversable_inside_the_margin(worlds):
    plane = worlds["plane"]
    margin = round(SMALL.spawn.edge_margin_m / SMALL.resolution_m)
    assert np.all(plane.heights == 0)
    assert plane.traversable[margin:-margin, margin:-margin].all()


def test_world_geometry_matches_config(worlds):
    border = 2 * SMALL.border_m
    assert worlds["train"].size == pytest.approx((SMALL.train_size_m + border,) * 2)
    assert worlds["2d"].size == pytest.approx((SMALL.test_size_m + border,) * 2)
    nav = SMALL.nav_tiles_per_side * SMALL.nav_tile_m
    assert worlds["nav2d"].size == pytest.approx((nav + border,) * 2)
    for world in worlds.values():
        assert world.heights.dtype == np.float32 and world.resolution == SMALL.resolution_m
        # centred on the world origin
        assert world.origin[0] + world.size[0] / 2 == pytest.approx(0.0)


# --- what the worlds contain --------------------------------------------------------------------------

def test_train_segments_have_the_paper_proportions(worlds):
    labels = train_segment_map(SMALL)
    assert labels.shape == worlds["train"].heights.shape
    content = labels[labels != BORDER_LABEL]
    shares = np.bincount(content, minlength=len(SEGMENTS)) / content.size
    np.testing.assert_allclose(shares, SMALL.segment_fractions, atol=1.5 / np.sqrt(content.size))
    # the segments are bands along x in the order of SEGMENTS
    assert np.all(np.diff(labels[labels.shape[0] // 2][labels[labels.shape[0] // 2] != BORDER_LABEL]) >= 0)


def test_each_train_segment_holds_its_terrain(worlds):
    labels, heights = train_segment_map(SMALL), worlds["train"].heights
    by_segment = {name: heights[labels == i] for i, name in enumerate(SEGMENTS)}
    # only the maze carries maze-height walls; the other segments stay below it
    assert by_segment["maze"].max() == pytest.approx(SMALL.maze_wall_height_m)
    for name in ("tiles", "patterns", "pillars"):
        assert by_segment[name].max() < SMALL.maze_wall_height_m
    # pillars stand out from their surfaces by at least the lowest pillar height
    assert by_segment["pillars"].max() >= RANGES.pillar_height_m[0]
    # randomised tiles include pits (stairs and ramps down)
    assert by_segment["tiles"].min() < 0
    # between the maze walls there are stair flights of the configured step heights
    maze = by_segment["maze"]
    flights = maze[(maze > 0) & (maze < SMALL.maze_wall_height_m)]
    assert flights.size > 0 and flights.max() <= 2 * SMALL.maze_step_height_m[1] + 1e-6


@pytest.mark.parametrize("name, has_2d, has_3d", [("2d", True, False), ("3d", False, True), ("2d3d", True, True)])
def test_test_worlds_hold_2d_and_3d_obstacles_as_named(worlds, name, has_2d, has_3d):
    heights = worlds[name].heights
    # 2D obstacles (walls, pillars) are taller than any 3D one (stairs, ramps, pits), which stay low
    assert (heights.max() > RANGES.max_rise_m) == has_2d
    assert ((np.abs(heights) > 0.01) & (heights <= RANGES.max_rise_m)).any() == has_3d
    assert (heights < -0.01).any() == has_3d


# --- obstacle ranges, measured on the drawn heights --------------------------------------------------

def _tiles(fn, n=60, ranges=RANGES):
    f = T.frame((61, 61), 0.05)
    return [fn(np.random.default_rng(seed), f, ranges) for seed in range(n)]


@pytest.mark.parametrize("fn", [T.stairs_up_tile, T.stairs_flight_tile])
def test_step_heights_span_the_configured_range(fn):
    steps = []
    for heights in _tiles(fn):
        levels = np.unique(np.round(heights, 6))
        rises = np.diff(levels)
        np.testing.assert_allclose(rises, rises[0], atol=1e-5)  # a staircase: equal steps
        assert levels.max() <= RANGES.max_rise_m + 1e-6
        steps.append(rises[0])
    lo, hi = RANGES.step_height_m
    assert lo <= min(steps) < lo + 0.05 and hi - 0.05 < max(steps) <= hi


@pytest.mark.parametrize("fn", [T.ramp_up_tile, T.ramp_flight_tile])
def test_ramp_angles_span_the_configured_range(fn):
    angles = [np.rad2deg(np.arctan(np.abs(np.diff(h, axis=1)).max() / 0.05)) for h in _tiles(fn)]
    lo, hi = RANGES.ramp_angle_deg
    assert lo - 0.1 <= min(angles) < lo + 5 and hi - 5 < max(angles) <= hi + 0.1


def test_pits_mirror_the_pyramids():
    up = _tiles(T.stairs_up_tile, n=3)
    down = _tiles(T.stairs_down_tile, n=3)
    for a, b in zip(up, down):
        np.testing.assert_allclose(a, -b)


@pytest.mark.parametrize("fn, lo_hi", [(T.walls_tile, RANGES.wall_height_m), (T.door_tile, RANGES.wall_height_m),
                                       (T.wall_rows_tile, RANGES.wall_height_m),
                                       (T.pillars_tile, RANGES.pillar_height_m),
                                       (T.pillar_grid_tile, RANGES.pillar_height_m)])
def test_walls_and_pillars_are_too_tall_to_step_over(fn, lo_hi):
    for heights in _tiles(fn, n=20):
        tops = np.unique(heights[heights > 0])
        assert tops.size > 0 and lo_hi[0] <= tops.min() and tops.max() <= lo_hi[1]


def test_door_gap_widths_stay_in_range():
    lo, hi = RANGES.door_width_m
    gaps = []
    for heights in _tiles(T.door_tile, n=30):
        wall = heights > 0
        along_x = wall.any(axis=1).sum() < wall.any(axis=0).sum()
        line = wall[np.flatnonzero(wall.any(axis=1))[0]] if along_x else wall[:, np.flatnonzero(wall.any(axis=0))[0]]
        gaps.append(np.count_nonzero(~line) * 0.05)
    assert lo - 0.05 <= min(gaps) < lo + 0.2 and hi - 0.2 < max(gaps) <= hi + 0.05


def test_maze_walls_form_a_connected_maze():
    rng = np.random.default_rng(0)
    horizontal, vertical = T.maze_walls(rng, 6, 8, loop_fraction=0.0, entrance_fraction=0.0)
    # a perfect maze on 48 cells opens exactly 47 inner walls and keeps the outer boundary closed
    opened = (~horizontal[1:-1]).sum() + (~vertical[:, 1:-1]).sum()
    assert opened == 6 * 8 - 1
    assert horizontal[[0, -1]].all() and vertical[:, [0, -1]].all()


# --- margins ------------------------------------------------------------------------------------------

@pytest.mark.parametrize("name", WORLD_NAMES)
def test_border_is_flat_and_margin_is_never_traversable(worlds, name):
    world = worlds[name]
    border = round(SMALL.border_m / SMALL.resolution_m)
    margin = round(SMALL.spawn.edge_margin_m / SMALL.resolution_m)
    ring = np.ones_like(world.traversable)
    ring[border:-border, border:-border] = False
    assert np.all(world.heights[ring] == 0)
    inner = np.zeros_like(world.traversable)
    inner[margin:-margin, margin:-margin] = True
    assert not world.traversable[~inner].any()


def test_tiles_keep_a_flat_rim(worlds):
    heights = worlds["3d"].heights
    border = round(SMALL.border_m / SMALL.resolution_m)
    rim = round(SMALL.tile_rim_m / SMALL.resolution_m)
    content = heights[border:-border, border:-border]
    n = content.shape[0]
    # the content is cut into near-equal tiles of about tile_m
    for edge in np.linspace(0, n, round(n * SMALL.resolution_m / SMALL.tile_m) + 1).round().astype(int):
        band = slice(max(edge - rim, 0), edge + rim)
        assert np.all(content[band] == 0) and np.all(content[:, band] == 0)


# --- spawns -------------------------------------------------------------------------------------------

@pytest.mark.parametrize("name", ["train", "2d3d", "nav3d"])
def test_spawns_lie_on_flat_ground_clear_of_obstacles(worlds, name):
    world = worlds[name]
    xy, yaw = sample_spawns(world, 0, 200)
    assert xy.shape == (200, 2) and yaw.shape == (200,)
    rows, cols = _cells(world, xy)
    assert world.traversable[rows, cols].all()
    half = round(SMALL.spawn.footprint_half_m / SMALL.resolution_m)
    for r, c in zip(rows, cols):
        patch = world.heights[r - half:r + half + 1, c - half:c + half + 1]
        assert patch.max() - patch.min() <= SMALL.spawn.max_height_range_m
        assert abs(world.heights[r, c]) <= SMALL.spawn.ground_tolerance_m
    assert np.all((-np.pi <= yaw) & (yaw < np.pi)) and yaw.std() > 1.0


def test_spawns_are_reproducible_and_seed_dependent(worlds):
    world = worlds["2d"]
    a, b = sample_spawns(world, 3, 50), sample_spawns(world, np.random.default_rng(3), 50)
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])
    assert not np.array_equal(sample_spawns(world, 4, 50)[0], a[0])


def test_traversable_excludes_obstacles_and_their_surroundings(worlds):
    world = worlds["2d"]
    half = round(SMALL.spawn.footprint_half_m / SMALL.resolution_m)
    rows, cols = np.nonzero(world.heights > 0.5)
    for r, c in zip(rows[::50], cols[::50]):
        assert not world.traversable[max(r - half, 0):r + half + 1, max(c - half, 0):c + half + 1].any()


# --- planning worlds ----------------------------------------------------------------------------------

@pytest.mark.parametrize("name", ["nav2d", "nav3d"])
def test_nav_tiles_put_the_obstacle_between_start_and_goal(name):
    world, tiles = build_nav_world(name, 7, SMALL)
    n = SMALL.nav_tiles_per_side ** 2
    assert tiles.start_xy.shape == (n, 2) and tiles.goal_xy.shape == (n, 2) and len(tiles.kind) == n
    np.testing.assert_allclose(tiles.goal_xy - tiles.start_xy, [[SMALL.nav_goal_distance_m, 0.0]] * n, atol=1e-6)
    np.testing.assert_array_equal(tiles.start_yaw, 0.0)
    np.testing.assert_array_equal(build_world(name, 7, SMALL).heights, world.heights)
    res, clear = SMALL.resolution_m, round(SMALL.spawn.footprint_half_m / SMALL.resolution_m)
    for start, goal in zip(tiles.start_xy, tiles.goal_xy):
        (r_s, r_g), (c_s, c_g) = _cells(world, np.stack([start, goal]))
        for r, c in ((r_s, c_s), (r_g, c_g)):
            assert np.all(world.heights[r - clear:r + clear + 1, c - clear:c + clear + 1] == 0)
        half_tile = round(SMALL.nav_tile_m / 2 / res)
        between = world.heights[r_s - half_tile + 1:r_s + half_tile, c_s + clear:c_g - clear]
        assert between.max() > 0.1


def test_nav3d_obstacles_span_the_benchmark_ranges():
    world, tiles = build_nav_world("nav3d", 1, dataclasses.replace(SMALL, nav_tiles_per_side=4))
    kinds = np.asarray(tiles.kind)
    steps, angles = tiles.param[kinds == "stairs"], tiles.param[kinds == "ramp"]
    assert steps.size == angles.size == 8
    lo, hi = SMALL.nav_step_height_m
    assert lo <= steps.min() < lo + (hi - lo) / 8 and hi - (hi - lo) / 8 < steps.max() <= hi
    lo, hi = SMALL.nav_ramp_angle_deg
    assert lo <= angles.min() < lo + (hi - lo) / 8 and hi - (hi - lo) / 8 < angles.max() <= hi
    # the drawn stairs really have the reported step height
    for start, goal, kind, param in zip(tiles.start_xy, tiles.goal_xy, tiles.kind, tiles.param):
        if kind == "stairs":
            (r, _), (c_s, c_g) = _cells(world, np.stack([start, goal]))
            profile = np.unique(np.round(world.heights[:, c_s:c_g + 1][r - 3:r + 4], 5))
            assert np.diff(profile).min() == pytest.approx(param, abs=1e-4)


def test_nav2d_has_each_obstacle_kind():
    _, tiles = build_nav_world("nav2d", 0, SMALL)
    assert set(tiles.kind) == {"pillars", "box", "cylinder", "wall", "cross"}


# --- the locomotion world ----------------------------------------------------------------------------

def _patch(world, config, level, column):
    """Heights [n, n] of the curriculum patch at (level, column)."""
    res, n = config.resolution_m, round(config.curriculum.patch_m / config.resolution_m)
    r0, c0 = round(config.border_m / res) + level * n, round(config.border_m / res) + column * n
    return world.heights[r0:r0 + n, c0:c0 + n]


def test_the_locomotion_world_rises_in_difficulty_row_by_row_its_slopes_and_stairs_level_at_the_edge(worlds):
    world, c = worlds["locomotion"], SMALL.curriculum
    stairs_up, stairs_down = c.kinds.index("stairs_up"), c.kinds.index("stairs_down")
    risers = []
    for level in range(c.levels):
        up, down = _patch(world, SMALL, level, stairs_up), _patch(world, SMALL, level, stairs_down)
        profile = up[len(up) // 2, : len(up) // 2]  # edge to centre along the patch's middle row
        steps = -np.diff(profile)
        risers.append(steps[steps > 1e-6])
        np.testing.assert_allclose(risers[-1], c.step_height(level), atol=1e-5)  # every riser the level's
        np.testing.assert_allclose(down.max(), -up.min(), atol=1e-5)  # a pyramid as high as the pit is deep
        for kind in ("slope", "stairs_up", "stairs_down"):
            patch = _patch(world, SMALL, level, c.kinds.index(kind))
            assert np.all(np.abs(patch[0]) < 1e-6) and np.all(np.abs(patch[:, 0]) < 1e-6)  # height 0 on the edge
    assert [len(r) for r in risers] == [len(risers[0])] * c.levels  # as many steps, each level higher
    assert c.step_height(0) == pytest.approx(0.05) and c.step_height(c.levels - 1) == pytest.approx(0.23)
    slope = _patch(world, SMALL, c.levels - 1, c.kinds.index("slope"))
    row = slope[len(slope) // 2]
    angle = np.degrees(np.arctan(np.abs(np.diff(row)).max() / SMALL.resolution_m))
    assert angle == pytest.approx(c.max_slope_deg, abs=0.5)


def test_curriculum_spawns_lie_on_the_flat_platform_of_a_patch_of_their_level(worlds):
    world, c = worlds["locomotion"], SMALL.curriculum
    xy, yaw = curriculum_spawns(world, 0, 50, SMALL)
    assert xy.shape == (c.levels, 50, 2) and yaw.shape == (c.levels, 50)
    for level in range(c.levels):
        rows, cols = _cells(world, xy[level])
        assert world.traversable[rows, cols].all()
        border = round(SMALL.border_m / SMALL.resolution_m)
        assert np.all((rows - border) // round(c.patch_m / SMALL.resolution_m) == level)
        half = round(SMALL.spawn.footprint_half_m / SMALL.resolution_m)
        for r, col in zip(rows, cols):
            footprint = world.heights[r - half:r + half + 1, col - half:col + half + 1]
            assert footprint.max() - footprint.min() < 1e-6
    np.testing.assert_array_equal(curriculum_spawns(world, 0, 50, SMALL)[0], xy)
    with pytest.raises(ValueError, match="has no curriculum levels"):
        curriculum_spawns(worlds["train"], 0, 50, SMALL)


# --- bad input ----------------------------------------------------------------------------------------

def test_unknown_world_name_lists_the_valid_names():
    with pytest.raises(ValueError, match="unknown world 'moon'") as info:
        build_world("moon", 0)
    assert all(name in str(info.value) for name in WORLD_NAMES)
    with pytest.raises(ValueError, match="nav2d, nav3d"):
        build_nav_world("train", 0)


@pytest.mark.parametrize("field, value", [("resolution_m", 0.0), ("train_size_m", -4.0), ("test_size_m", 0.0),
                                          ("tile_m", -1.0), ("nav_tiles_per_side", 0), ("border_m", -1.0)])
def test_non_positive_sizes_are_rejected_by_name(field, value):
    with pytest.raises(ValueError, match=f"WorldConfig.{field}"):
        build_world("train" if "nav" not in field else "nav2d", 0, dataclasses.replace(SMALL, **{field: value}))


def test_bad_fractions_seed_and_spawn_count_are_rejected():
    with pytest.raises(ValueError, match="segment_fractions"):
        build_world("train", 0, dataclasses.replace(SMALL, segment_fractions=(0.5, 0.5, 0.5, -0.5)))
    with pytest.raises(ValueError, match="seed"):
        build_world("2d", -1, SMALL)
    world = build_world("plane", 0, SMALL)
    for n in (0, -3):
        with pytest.raises(ValueError, match="n must be a positive integer"):
            sample_spawns(world, 0, n)
