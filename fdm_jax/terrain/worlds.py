"""The worlds: seeded layouts of tiles (:mod:`fdm_jax.terrain.tiles`) as one height grid each.

- ``train``: four segments side by side along x, in the paper's proportions (randomised tiles 44 %,
  structured patterns 22 %, pillars on varied surfaces 12 %, a maze with stair flights 22 %);
- ``plane``, ``2d`` (walls, doors, pillars, maze pieces), ``3d`` (stairs, ramps), ``2d3d`` (both): test worlds;
- ``nav2d`` (pillars, single box / cylinder / wall, crosses) and ``nav3d`` (ramps, stairs): one planning
  episode per tile; see :func:`build_nav_world` for the starts and goals;
- ``locomotion``: legged_gym's terrain-curriculum grid, rows of rising difficulty, where locomotion
  policies learn (:class:`CurriculumTerrain`, :func:`curriculum_spawns`).

Every world is a pure function of (config, seed), surrounded by a flat border, with its traversable
vertices (:func:`fdm_jax.terrain.spawn.traversable_mask`) computed from the heights.
"""

from __future__ import annotations

import dataclasses
import functools

import numpy as np

from fdm_jax.terrain import tiles as T
from fdm_jax.terrain.grid import World
from fdm_jax.terrain.spawn import SpawnConfig, traversable_mask


@dataclasses.dataclass(frozen=True)
class CurriculumTerrain:
    """legged_gym's terrain-curriculum grid (its `Terrain.curiculum`), with ANYmal's sizes, which our
    quadruped shares: `levels` rows of square patches of `patch_m`, row l of difficulty
    d = l / (levels - 1), one column per entry of `kinds`, in legged_gym's proportions:

    - ``slope`` (a pit), ``rough_slope`` (a pyramid, with noise of `rough_amplitude_m` on a
      `rough_wavelength_m` lattice): slopes of d * max_slope_deg;
    - ``stairs_up`` (a pit, climbed out of), ``stairs_down`` (a pyramid, walked down from): risers of
      step_height_m[0] + d * (step_height_m[1] - step_height_m[0]) and treads of `tread_m`;
    - ``discrete``: `discrete_rects` rectangles of sides in `discrete_size_m`, each raised or sunk by the
      level's height in `discrete_height_m` or half of it.

    Unlike the other worlds nothing here is impassable: every level is terrain a policy should learn to
    walk. Each patch is flat on a `platform_m` square at its centre, where robots spawn (within
    `spawn_half_m` of the centre); slopes and stairs are at height 0 on their edge, so that they join
    their neighbours with no step but the rough and discrete patches' own.
    """

    levels: int = 10
    patch_m: float = 8.0
    kinds: tuple[str, ...] = ("slope", "rough_slope", "stairs_up", "stairs_up", "stairs_up", "stairs_up",
                              "stairs_down", "stairs_down", "discrete", "discrete")
    platform_m: float = 3.0
    spawn_half_m: float = 1.0
    max_slope_deg: float = 22.9  # legged_gym's 0.4 rad
    rough_amplitude_m: float = 0.05
    rough_wavelength_m: float = 0.2
    step_height_m: tuple[float, float] = (0.05, 0.23)
    tread_m: float = 0.31
    discrete_height_m: tuple[float, float] = (0.05, 0.25)
    discrete_size_m: tuple[float, float] = (1.0, 2.0)
    discrete_rects: int = 20

    def difficulty(self, level: int) -> float:
        return level / max(self.levels - 1, 1)

    def step_height(self, level: int) -> float:
        return _at(self.step_height_m, self.difficulty(level))


@dataclasses.dataclass(frozen=True)
class WorldConfig:
    """Sizes of every world (metres unless named otherwise).

    The grid resolution is 0.05 m so that stair edges are sharp against the 0.1 m height scan. The
    paper's training world is larger; pass a bigger ``train_size_m`` for it.
    """

    resolution_m: float = 0.05
    train_size_m: float = 40.0  # side of the square content of the training world
    test_size_m: float = 24.0  # side of the content of each test world
    border_m: float = 6.0  # flat ground around the content of every world
    tile_m: float = 4.0  # nominal tile side; segments are cut into whole tiles close to it
    tile_rim_m: float = 0.5  # flat ground inside each tile's edge, so neighbouring tiles never merge
    segment_fractions: tuple[float, float, float, float] = (0.44, 0.22, 0.12, 0.22)
    maze_cell_m: float = 1.25
    maze_wall_height_m: float = 3.0
    maze_wall_thickness_m: float = 0.1
    maze_step_height_m: tuple[float, float] = (0.15, 0.25)
    nav_tile_m: float = 8.0
    nav_tiles_per_side: int = 4
    nav_goal_distance_m: float = 4.0
    nav_step_height_m: tuple[float, float] = (0.15, 0.40)
    nav_ramp_angle_deg: tuple[float, float] = (15.0, 45.0)
    obstacles: T.ObstacleRanges = dataclasses.field(default_factory=T.ObstacleRanges)
    spawn: SpawnConfig = dataclasses.field(default_factory=SpawnConfig)
    curriculum: CurriculumTerrain = dataclasses.field(default_factory=CurriculumTerrain)


@dataclasses.dataclass(frozen=True)
class NavTiles:
    """The planning episodes of a nav world, one per tile.

    start_xy: [n, 2] world metres, the tile origins, where a robot starts with yaw ``start_yaw`` [n] (0).
    goal_xy: [n, 2] world metres, ``nav_goal_distance_m`` ahead (+x) of the start; the obstacle lies between.
    kind: the obstacle of each tile; param: [n] its drawn size (stairs: step height m; ramp: angle deg;
        box, cylinder: side or diameter m; wall, cross: wall length m; pillars: how many).
    """

    start_xy: np.ndarray
    goal_xy: np.ndarray
    start_yaw: np.ndarray
    kind: tuple[str, ...]
    param: np.ndarray


SEGMENTS = ("tiles", "patterns", "pillars", "maze")
BORDER_LABEL = -1

TRAIN_RANDOM_TILES: dict[str, T.TileFn] = {
    "stairs_up": T.stairs_up_tile, "stairs_down": T.stairs_down_tile, "ramp_up": T.ramp_up_tile,
    "ramp_down": T.ramp_down_tile, "flat": T.flat_tile, "rough": T.rough_tile, "walls": T.walls_tile,
    "door": T.door_tile,
}
TRAIN_PATTERN_TILES: dict[str, T.TileFn] = {
    "stairs": T.stairs_flight_tile, "ramps": T.ramp_flight_tile, "walls": T.wall_rows_tile,
    "boxes": T.box_grid_tile, "pillars": T.pillar_grid_tile,
}
_TILES_2D = ("walls", "door", "pillars", "maze")
_TILES_3D = ("stairs_up", "stairs_down", "ramp_up", "ramp_down", "stairs_flight", "ramp_flight")
TEST_WORLD_TILES: dict[str, tuple[str, ...]] = {
    "plane": ("flat",), "2d": _TILES_2D, "3d": _TILES_3D, "2d3d": _TILES_2D + _TILES_3D,
}
NAV_KINDS: dict[str, tuple[str, ...]] = {
    "nav2d": ("pillars", "box", "cylinder", "wall", "cross"), "nav3d": ("stairs", "ramp"),
}
WORLD_NAMES: tuple[str, ...] = ("train",) + tuple(TEST_WORLD_TILES) + tuple(NAV_KINDS) + ("locomotion",)


# --- validation ---------------------------------------------------------------------------------------

def _check_config(config: WorldConfig) -> None:
    positive = ("resolution_m", "train_size_m", "test_size_m", "tile_m", "maze_cell_m", "maze_wall_height_m",
                "maze_wall_thickness_m", "nav_tile_m", "nav_tiles_per_side", "nav_goal_distance_m")
    for name in positive:
        if not getattr(config, name) > 0:
            raise ValueError(f"WorldConfig.{name} must be positive, got {getattr(config, name)!r}")
    for name in ("border_m", "tile_rim_m"):
        if getattr(config, name) < 0:
            raise ValueError(f"WorldConfig.{name} must be >= 0, got {getattr(config, name)!r}")
    fractions = config.segment_fractions
    if len(fractions) != len(SEGMENTS) or min(fractions) <= 0 or not np.isclose(sum(fractions), 1.0):
        raise ValueError(f"WorldConfig.segment_fractions must be {len(SEGMENTS)} positive shares of "
                         f"{SEGMENTS} summing to 1, got {fractions!r}")
    if 2 * config.tile_rim_m >= config.tile_m:
        raise ValueError(f"WorldConfig.tile_rim_m ({config.tile_rim_m}) leaves no room inside tiles of "
                         f"tile_m = {config.tile_m}; make it smaller than tile_m / 2")
    terrain = config.curriculum
    if terrain.levels < 1 or not terrain.kinds or set(terrain.kinds) - set(CURRICULUM_PATCHES):
        raise ValueError(f"WorldConfig.curriculum: levels = {terrain.levels} must be >= 1 and kinds "
                         f"{terrain.kinds!r} a non-empty choice of {', '.join(CURRICULUM_PATCHES)}")
    if not 2 * terrain.spawn_half_m < terrain.platform_m < terrain.patch_m:
        raise ValueError(f"WorldConfig.curriculum: need 2 * spawn_half_m ({terrain.spawn_half_m}) < platform_m "
                         f"({terrain.platform_m}) < patch_m ({terrain.patch_m}), so robots spawn on the flat")
    if config.nav_goal_distance_m >= config.nav_tile_m:
        raise ValueError(f"WorldConfig.nav_goal_distance_m ({config.nav_goal_distance_m}) must be shorter "
                         f"than nav_tile_m ({config.nav_tile_m}) so start and goal lie in one tile")


def _check_seed(seed) -> None:
    if not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")


# --- layout helpers -----------------------------------------------------------------------------------

def _vertices(length_m: float, resolution: float) -> int:
    return int(round(length_m / resolution)) + 1


def _split(n: int, parts: int) -> np.ndarray:
    """Boundaries [parts + 1] cutting n vertices into ``parts`` near-equal runs."""
    return np.linspace(0, n, parts + 1).round().astype(int)


def _balanced_kinds(rng: np.random.Generator, kinds: tuple[str, ...], n: int) -> list[str]:
    """``n`` kinds in random order, each kind as often as the others (within one)."""
    return [kinds[i] for i in rng.permutation(np.resize(np.arange(len(kinds)), n))]


def _draw_tile(fn: T.TileFn, rng, shape: tuple[int, int], config: WorldConfig) -> np.ndarray:
    """One tile [ny, nx]: ``fn`` drawn inside the rim, flat ground on the rim."""
    rim = int(round(config.tile_rim_m / config.resolution_m))
    inner = T.frame((shape[0] - 2 * rim, shape[1] - 2 * rim), config.resolution_m)
    return np.pad(fn(rng, inner, config.obstacles), rim)


def _tile_layout(rng, shape: tuple[int, int], kinds: tuple[str, ...], fns: dict[str, T.TileFn],
                 config: WorldConfig) -> np.ndarray:
    """Cut a region [ny, nx] into tiles of about ``tile_m`` and fill them with balanced random ``kinds``."""
    rows = _split(shape[0], max(1, round(shape[0] * config.resolution_m / config.tile_m)))
    cols = _split(shape[1], max(1, round(shape[1] * config.resolution_m / config.tile_m)))
    chosen = iter(_balanced_kinds(rng, kinds, (len(rows) - 1) * (len(cols) - 1)))
    heights = np.zeros(shape)
    for r0, r1 in zip(rows[:-1], rows[1:]):
        for c0, c1 in zip(cols[:-1], cols[1:]):
            heights[r0:r1, c0:c1] = _draw_tile(fns[next(chosen)], rng, (r1 - r0, c1 - c0), config)
    return heights


def _maze_tile_fn(config: WorldConfig, with_stairs: bool) -> T.TileFn:
    return functools.partial(T.maze_tile, cell=config.maze_cell_m, height=config.maze_wall_height_m,
                             thickness=config.maze_wall_thickness_m,
                             step_height_m=config.maze_step_height_m if with_stairs else None)


def _finish(name: str, seed: int, content: np.ndarray, config: WorldConfig) -> World:
    """Surround the content with the flat border and mark the traversable vertices."""
    heights = np.pad(content, int(round(config.border_m / config.resolution_m))).astype(np.float32)
    return World.from_heights(heights, config.resolution_m, name=name, seed=seed,
                              traversable=traversable_mask(heights, config.resolution_m, config.spawn))


# --- the training world -------------------------------------------------------------------------------

def _segment_bounds(config: WorldConfig) -> np.ndarray:
    """Column boundaries [5] of the four training segments within the content."""
    n = _vertices(config.train_size_m, config.resolution_m)
    return np.round(np.cumsum((0.0,) + tuple(config.segment_fractions)) * n).astype(int)


def train_segment_map(config: WorldConfig | None = None) -> np.ndarray:
    """Segment of every vertex of the training world [ny, nx] int8: an index into SEGMENTS, or
    BORDER_LABEL on the flat border. The layout depends on the config only, not on the seed."""
    config = config or WorldConfig()
    _check_config(config)
    n = _vertices(config.train_size_m, config.resolution_m)
    bounds = _segment_bounds(config)
    labels = np.repeat(np.arange(len(SEGMENTS), dtype=np.int8), np.diff(bounds))[None].repeat(n, 0)
    border = int(round(config.border_m / config.resolution_m))
    return np.pad(labels, border, constant_values=BORDER_LABEL)


def _train_content(rng, config: WorldConfig) -> np.ndarray:
    n = _vertices(config.train_size_m, config.resolution_m)
    bounds = _segment_bounds(config)
    widths = np.diff(bounds)
    pillar_fns = {"pillars": T.pillars_on_surface_tile}
    parts = [
        _tile_layout(rng, (n, widths[0]), tuple(TRAIN_RANDOM_TILES), TRAIN_RANDOM_TILES, config),
        _tile_layout(rng, (n, widths[1]), tuple(TRAIN_PATTERN_TILES), TRAIN_PATTERN_TILES, config),
        _tile_layout(rng, (n, widths[2]), tuple(pillar_fns), pillar_fns, config),
        _draw_tile(_maze_tile_fn(config, with_stairs=True), rng, (n, widths[3]), config),
    ]
    return np.concatenate(parts, axis=1)


# --- the test worlds ----------------------------------------------------------------------------------

def _test_tile_fns(config: WorldConfig) -> dict[str, T.TileFn]:
    return {
        "flat": T.flat_tile, "walls": T.walls_tile, "door": T.door_tile, "pillars": T.pillars_tile,
        "maze": _maze_tile_fn(config, with_stairs=False), "stairs_up": T.stairs_up_tile,
        "stairs_down": T.stairs_down_tile, "ramp_up": T.ramp_up_tile, "ramp_down": T.ramp_down_tile,
        "stairs_flight": T.stairs_flight_tile, "ramp_flight": T.ramp_flight_tile,
    }


def _test_content(name: str, rng, config: WorldConfig) -> np.ndarray:
    n = _vertices(config.test_size_m, config.resolution_m)
    return _tile_layout(rng, (n, n), TEST_WORLD_TILES[name], _test_tile_fns(config), config)


# --- the planning worlds ------------------------------------------------------------------------------

# The obstacle stays within this many metres of the tile centre along x, clear of start and goal.
_NAV_OBSTACLE_HALF_RUN_M = 1.5
_NAV_OBSTACLE_WIDTH_M = (2.0, 4.0)


def _at(lo_hi, quantile: float) -> float:
    return lo_hi[0] + quantile * (lo_hi[1] - lo_hi[0])


def _nav_flight(fn: T.TileFn, pinned: T.ObstacleRanges, rng, f: T.Frame) -> np.ndarray:
    """A flight (stairs or ramp, from the training world's tile functions) across the path, of random
    width, its run kept within _NAV_OBSTACLE_HALF_RUN_M of the centre, clear of start and goal."""
    cols = np.flatnonzero(np.abs(f.x[0]) <= _NAV_OBSTACLE_HALF_RUN_M)
    run = T.Frame(f.x[:, cols], f.y[:, cols], float(np.abs(f.x[0, cols]).max()), f.half_y, f.resolution)
    heights = np.zeros(f.shape)
    heights[:, cols] = fn(rng, run, pinned, width=T.uniform(rng, _NAV_OBSTACLE_WIDTH_M))
    return heights


def _nav_stairs(rng, f, q, config):
    step = _at(config.nav_step_height_m, q)
    pinned = dataclasses.replace(config.obstacles, step_height_m=(step, step))
    return _nav_flight(T.stairs_flight_tile, pinned, rng, f), step


def _nav_ramp(rng, f, q, config):
    angle = _at(config.nav_ramp_angle_deg, q)
    pinned = dataclasses.replace(config.obstacles, ramp_angle_deg=(angle, angle))
    return _nav_flight(T.ramp_flight_tile, pinned, rng, f), angle


def _nav_box(rng, f, q, config):
    side = _at(config.obstacles.box_size_m, q)
    x, y = T.local(f, yaw=rng.uniform(0, np.pi / 2))
    return T.box(x, y, side, side, T.uniform(rng, config.obstacles.wall_height_m)), side


def _nav_cylinder(rng, f, q, config):
    diameter = _at(config.obstacles.box_size_m, q)
    return T.cylinder(f.x, f.y, diameter / 2, T.uniform(rng, config.obstacles.wall_height_m)), diameter


def _nav_wall(rng, f, q, config):
    """A wall across the path (along y)."""
    ranges = config.obstacles
    length = _at(_NAV_OBSTACLE_WIDTH_M, q)
    return T.box(f.x, f.y, T.uniform(rng, ranges.wall_thickness_m), length,
                 T.uniform(rng, ranges.wall_height_m)), length


def _nav_cross(rng, f, q, config):
    """Two crossing walls at a random yaw; arms short enough to stay clear of start and goal at any yaw."""
    ranges = config.obstacles
    length = _at((1.0, 2 * _NAV_OBSTACLE_HALF_RUN_M - 0.5), q)
    thickness, height = T.uniform(rng, ranges.wall_thickness_m), T.uniform(rng, ranges.wall_height_m)
    x, y = T.local(f, yaw=rng.uniform(0, np.pi / 2))
    return np.maximum(T.box(x, y, thickness, length, height), T.box(x, y, length, thickness, height)), length


def _nav_pillars(rng, f, q, config):
    """A cluster of pillars of varied width around the centre."""
    ranges = config.obstacles
    count = int(round(_at(ranges.pillars_per_tile, q)))
    heights = np.zeros(f.shape)
    for _ in range(count):
        centre = rng.uniform(-_NAV_OBSTACLE_HALF_RUN_M + 0.5, _NAV_OBSTACLE_HALF_RUN_M - 0.5, 2)
        heights = np.maximum(heights, T.pillar(*T.local(f, centre), T.uniform(rng, ranges.pillar_width_m),
                                               T.uniform(rng, ranges.pillar_height_m), rng.random() < 0.5))
    return heights, float(count)


# kind -> (rng, tile frame, quantile in [0, 1) of the key size, config) -> (heights [ny, nx], key size)
NAV_OBSTACLES = {
    "pillars": _nav_pillars, "box": _nav_box, "cylinder": _nav_cylinder, "wall": _nav_wall,
    "cross": _nav_cross, "stairs": _nav_stairs, "ramp": _nav_ramp,
}


def build_nav_world(name: str, seed: int, config: WorldConfig | None = None) -> tuple[World, NavTiles]:
    """A planning world (``nav2d`` or ``nav3d``) and its episodes: ``nav_tiles_per_side``^2 tiles of
    ``nav_tile_m``, each with one obstacle midway between the tile's start and goal."""
    if name not in NAV_KINDS:
        raise ValueError(f"unknown planning world {name!r}; valid names: {', '.join(NAV_KINDS)}")
    config = config or WorldConfig()
    _check_config(config)
    _check_seed(seed)
    rng = np.random.default_rng(seed)
    k, res = config.nav_tiles_per_side, config.resolution_m
    # Tiles of n_tile vertices abut at a pitch of exactly nav_tile_m; one closing row and column of
    # vertices makes the content k * nav_tile_m wide.
    n_tile = int(round(config.nav_tile_m / res))
    f = T.frame((n_tile, n_tile), res)
    kinds = NAV_KINDS[name]
    order = _balanced_kinds(rng, kinds, k * k)
    content = np.zeros((k * n_tile + 1, k * n_tile + 1))
    centres, params = [], []
    seen = {kind: 0 for kind in kinds}
    per_kind = {kind: order.count(kind) for kind in kinds}
    for index, kind in enumerate(order):
        r, c = divmod(index, k)
        # Stratified quantile: the i-th tile of a kind draws from the i-th slice of its range.
        quantile = (seen[kind] + rng.random()) / per_kind[kind]
        seen[kind] += 1
        heights, param = NAV_OBSTACLES[kind](rng, f, quantile, config)
        content[r * n_tile:(r + 1) * n_tile, c * n_tile:(c + 1) * n_tile] = heights
        centres.append(((c * n_tile + (n_tile - 1) / 2), (r * n_tile + (n_tile - 1) / 2)))
        params.append(param)
    world = _finish(name, seed, content, config)
    border = int(round(config.border_m / res))
    centre_xy = np.asarray(world.origin) + res * (np.asarray(centres) + border)
    half_goal = np.array([config.nav_goal_distance_m / 2, 0.0])
    tiles = NavTiles(start_xy=centre_xy - half_goal, goal_xy=centre_xy + half_goal, start_yaw=np.zeros(k * k),
                     kind=tuple(order), param=np.asarray(params))
    return world, tiles


# --- the locomotion-training world -------------------------------------------------------------------

def _patch_slope(rng, f, d, c: CurriculumTerrain, sign: float, noise: bool) -> np.ndarray:
    run = f.half_x - c.platform_m / 2
    heights = sign * T.slope(T.square_distance(f.x, f.y), np.deg2rad(d * c.max_slope_deg), run, c.platform_m / 2)
    if noise:
        off_platform = T.square_distance(f.x, f.y) > c.platform_m / 2
        heights = heights + off_platform * T.rough(f, rng, c.rough_amplitude_m, c.rough_wavelength_m)
    return heights


def _patch_stairs(rng, f, d, c: CurriculumTerrain, sign: float) -> np.ndarray:
    n_steps = int((f.half_x - c.platform_m / 2) // c.tread_m)
    step = _at(c.step_height_m, d)
    return sign * T.staircase(T.square_distance(f.x, f.y), step, c.tread_m, n_steps, c.platform_m / 2)


def _patch_discrete(rng, f, d, c: CurriculumTerrain) -> np.ndarray:
    height = _at(c.discrete_height_m, d)
    heights = np.zeros(f.shape)
    for _ in range(c.discrete_rects):
        size = rng.uniform(*c.discrete_size_m, 2)
        centre = rng.uniform([-f.half_x, -f.half_y], [f.half_x, f.half_y])
        x, y = T.local(f, centre)
        rect = (np.abs(x) <= size[0] / 2) & (np.abs(y) <= size[1] / 2)
        heights = np.where(rect, rng.choice([-height, -height / 2, height / 2, height]), heights)
    return np.where(T.square_distance(f.x, f.y) <= c.platform_m / 2, 0.0, heights)


# kind -> (rng, patch frame, difficulty in [0, 1], CurriculumTerrain) -> heights [ny, nx]
CURRICULUM_PATCHES = {
    "slope": functools.partial(_patch_slope, sign=-1.0, noise=False),
    "rough_slope": functools.partial(_patch_slope, sign=1.0, noise=True),
    "stairs_up": functools.partial(_patch_stairs, sign=-1.0),
    "stairs_down": functools.partial(_patch_stairs, sign=1.0),
    "discrete": _patch_discrete,
}


def _curriculum_centres(world: World, config: WorldConfig) -> np.ndarray:
    """World xy [levels, len(kinds), 2] of every patch's centre, row l = level l."""
    c, res = config.curriculum, config.resolution_m
    n_patch = int(round(c.patch_m / res))
    border = int(round(config.border_m / res))
    rows, cols = np.meshgrid(np.arange(c.levels), np.arange(len(c.kinds)), indexing="ij")
    vertex = np.stack([cols, rows], -1) * n_patch + (n_patch - 1) / 2 + border
    return np.asarray(world.origin) + res * vertex


def _build_curriculum_world(seed: int, config: WorldConfig) -> World:
    c, res = config.curriculum, config.resolution_m
    rng = np.random.default_rng(seed)
    n_patch = int(round(c.patch_m / res))
    f = T.frame((n_patch, n_patch), res)
    content = np.zeros((c.levels * n_patch + 1, len(c.kinds) * n_patch + 1))
    for level in range(c.levels):
        for column, kind in enumerate(c.kinds):
            patch = CURRICULUM_PATCHES[kind](rng, f, c.difficulty(level), c)
            content[level * n_patch:(level + 1) * n_patch, column * n_patch:(column + 1) * n_patch] = patch
    # Robots spawn on the patches' central platforms only: the pits and pyramids put them off height 0,
    # where the other worlds' traversable mask would refuse them.
    platforms = np.zeros(content.shape, bool)
    platforms[:-1, :-1] = np.tile(T.square_distance(f.x, f.y) <= c.spawn_half_m, (c.levels, len(c.kinds)))
    border = int(round(config.border_m / res))
    return World.from_heights(np.pad(content, border).astype(np.float32), res, name="locomotion", seed=seed,
                              traversable=np.pad(platforms, border))


def curriculum_spawns(world: World, seed: int, per_level: int,
                      config: WorldConfig | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Spawn poses of the ``locomotion`` world by level: xy [levels, per_level, 2] world m, on a random
    patch of the level within ``spawn_half_m`` of its centre, and yaw [levels, per_level] rad, uniform
    (legged_gym's env origins with their 1 m random offset)."""
    config = config or WorldConfig()
    if world.name != "locomotion":
        raise ValueError(f"curriculum_spawns: world {world.name!r} has no curriculum levels; build "
                         "build_world('locomotion', seed)")
    c = config.curriculum
    rng = np.random.default_rng(seed)
    centres = _curriculum_centres(world, config)
    columns = rng.integers(0, len(c.kinds), (c.levels, per_level))
    xy = centres[np.arange(c.levels)[:, None], columns] + rng.uniform(-c.spawn_half_m, c.spawn_half_m,
                                                                      (c.levels, per_level, 2))
    yaw = rng.uniform(-np.pi, np.pi, (c.levels, per_level))
    return xy.astype(np.float32), yaw.astype(np.float32)


# --- entry point --------------------------------------------------------------------------------------

def build_world(name: str, seed: int, config: WorldConfig | None = None) -> World:
    """The world ``name`` (one of WORLD_NAMES) drawn from ``seed``; the same (name, seed, config) always
    gives the same heights and traversable mask."""
    if name not in WORLD_NAMES:
        raise ValueError(f"unknown world {name!r}; valid names: {', '.join(WORLD_NAMES)}")
    if name in NAV_KINDS:
        return build_nav_world(name, seed, config)[0]
    config = config or WorldConfig()
    _check_config(config)
    _check_seed(seed)
    if name == "locomotion":
        return _build_curriculum_world(seed, config)
    rng = np.random.default_rng(seed)
    content = _train_content(rng, config) if name == "train" else _test_content(name, rng, config)
    return _finish(name, seed, content, config)
