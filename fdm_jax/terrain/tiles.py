"""Tile primitives: pure numpy functions that draw one kind of terrain onto a rectangular patch.

A patch is described by a :class:`Frame`: the metric coordinates of its vertices relative to the patch
centre (x along columns, y along rows, as in :mod:`fdm_jax.terrain.grid`). Primitives return height
arrays [ny, nx] (metres, relative to the ground level 0) and compose by ``np.maximum`` (an obstacle on
the ground) or ``+`` (an obstacle on a surface). Obstacles are placed by shifting and rotating the
coordinates (:func:`local`), so one primitive serves every position and orientation.

The ``*_tile`` functions draw a whole randomised tile of one kind from an ``np.random.Generator`` and the
obstacle ranges; the worlds (:mod:`fdm_jax.terrain.worlds`) are layouts of these tiles.
"""

from __future__ import annotations

import dataclasses
from typing import Callable

import numpy as np


@dataclasses.dataclass(frozen=True)
class ObstacleRanges:
    """Ranges (lo, hi) from which obstacle dimensions are drawn uniformly.

    They span what the platforms can and cannot cross (a quadruped climbs about 0.15-0.25 m steps and
    20-30 deg ramps; 0.4 m steps and 45 deg ramps stop it), so the model has both sides to learn from.
    Walls and pillars are tall enough that no robot steps over them and that a horizontal lidar at base
    height (about 0.5 m) sees them.
    """

    step_height_m: tuple[float, float] = (0.05, 0.40)
    tread_m: tuple[float, float] = (0.25, 0.40)
    ramp_angle_deg: tuple[float, float] = (5.0, 45.0)
    # Stairs and ramps stop rising here, below the lowest wall: a 45 deg ramp is a hump, not a tower,
    # and no 3D obstacle is as tall as a 2D one.
    max_rise_m: float = 0.8
    wall_height_m: tuple[float, float] = (1.0, 2.0)
    wall_thickness_m: tuple[float, float] = (0.1, 0.4)
    wall_length_m: tuple[float, float] = (1.0, 3.0)
    # A door narrower than the robot (about 0.6 m wide) is an obstacle, a wider one a passage.
    door_width_m: tuple[float, float] = (0.5, 1.5)
    pillar_width_m: tuple[float, float] = (0.2, 1.0)
    pillar_height_m: tuple[float, float] = (1.0, 2.0)
    pillars_per_tile: tuple[int, int] = (2, 6)
    box_size_m: tuple[float, float] = (0.4, 1.5)
    # Low boxes are steps onto a platform, high ones are obstacles.
    box_height_m: tuple[float, float] = (0.05, 0.6)
    rough_amplitude_m: tuple[float, float] = (0.02, 0.10)
    rough_wavelength_m: tuple[float, float] = (0.2, 1.0)
    # Gap between repeated obstacles in structured patterns.
    pattern_spacing_m: tuple[float, float] = (0.8, 2.0)


@dataclasses.dataclass(frozen=True)
class Frame:
    """Vertex coordinates of a rectangular patch, relative to its centre.

    x, y: [ny, nx] metres. half_x, half_y: half extents, metres.
    """

    x: np.ndarray
    y: np.ndarray
    half_x: float
    half_y: float
    resolution: float

    @property
    def shape(self) -> tuple[int, int]:
        return self.x.shape


def frame(shape: tuple[int, int], resolution: float) -> Frame:
    """The frame of a patch of ``shape`` = (ny, nx) vertices spaced ``resolution`` metres apart."""
    ny, nx = shape
    half_x, half_y = (nx - 1) * resolution / 2, (ny - 1) * resolution / 2
    x = np.arange(nx) * resolution - half_x
    y = np.arange(ny) * resolution - half_y
    xx, yy = np.meshgrid(x, y)
    return Frame(xx, yy, half_x, half_y, resolution)


def local(f: Frame, centre_xy=(0.0, 0.0), yaw: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Coordinates [ny, nx] in an obstacle frame at ``centre_xy`` (patch metres) rotated by ``yaw`` (rad)."""
    dx, dy = f.x - centre_xy[0], f.y - centre_xy[1]
    c, s = np.cos(yaw), np.sin(yaw)
    return c * dx + s * dy, -s * dx + c * dy


# --- distance fields and profiles: stairs and ramps are a height profile over a distance --------------

def square_distance(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Chebyshev distance to the centre: concentric squares, for pyramids climbable from every side."""
    return np.maximum(np.abs(x), np.abs(y))


def strip_distance(x: np.ndarray, y: np.ndarray, width: float) -> np.ndarray:
    """Distance along x within a strip of ``width`` (m) across y; infinite outside: a flight or a hump."""
    return np.where(np.abs(y) <= width / 2, np.abs(x), np.inf)


def staircase(r: np.ndarray, step_height: float, tread: float, n_steps: int, top_half: float) -> np.ndarray:
    """Stairs rising towards r = 0: ``n_steps`` steps of ``tread`` m around a top of half-width ``top_half``."""
    level = np.floor((top_half + n_steps * tread - r) / tread) + 1
    return np.clip(level, 0, n_steps) * step_height


def slope(r: np.ndarray, angle: float, run: float, top_half: float) -> np.ndarray:
    """A ramp of ``angle`` (rad) rising over ``run`` m towards a top of half-width ``top_half``."""
    return np.tan(angle) * np.clip(top_half + run - r, 0.0, run)


# --- solid shapes -------------------------------------------------------------------------------------

def box(x: np.ndarray, y: np.ndarray, size_x: float, size_y: float, height: float) -> np.ndarray:
    """A box of ``size_x`` by ``size_y`` m and ``height`` m centred on the origin of (x, y)."""
    return np.where((np.abs(x) <= size_x / 2) & (np.abs(y) <= size_y / 2), height, 0.0)


def cylinder(x: np.ndarray, y: np.ndarray, radius: float, height: float) -> np.ndarray:
    """A round column of ``radius`` m and ``height`` m centred on the origin of (x, y)."""
    return np.where(x**2 + y**2 <= radius**2, height, 0.0)


def pillar(x: np.ndarray, y: np.ndarray, width: float, height: float, round_: bool) -> np.ndarray:
    """A round (diameter ``width``) or square (side ``width``) pillar of ``height`` m."""
    return cylinder(x, y, width / 2, height) if round_ else box(x, y, width, width, height)


def rough(f: Frame, rng: np.random.Generator, amplitude: float, wavelength: float) -> np.ndarray:
    """Smoothed noise: uniform heights in [-amplitude, amplitude] on a ``wavelength`` lattice, bilinear between."""
    nx_coarse = int(np.ceil(2 * f.half_x / wavelength)) + 2
    ny_coarse = int(np.ceil(2 * f.half_y / wavelength)) + 2
    coarse = rng.uniform(-amplitude, amplitude, (ny_coarse, nx_coarse))
    u = (f.x[0] + f.half_x) / wavelength
    v = (f.y[:, 0] + f.half_y) / wavelength
    j, i = np.floor(u).astype(int), np.floor(v).astype(int)
    fu, fv = (u - j)[None, :], (v - i)[:, None]
    along_x = coarse[:, j] * (1 - fu) + coarse[:, j + 1] * fu
    return along_x[i] * (1 - fv) + along_x[i + 1] * fv


# --- mazes --------------------------------------------------------------------------------------------

def maze_walls(rng: np.random.Generator, rows: int, cols: int, loop_fraction: float = 0.1,
               entrance_fraction: float = 0.3) -> tuple[np.ndarray, np.ndarray]:
    """A random maze on a rows x cols cell lattice (depth-first, then ``loop_fraction`` of walls removed).

    Returns (horizontal [rows + 1, cols], vertical [rows, cols + 1]) bool: horizontal[k, c] is the wall
    below cell row k along column c, vertical[r, k] the wall left of cell column k along row r. The
    outer walls keep ``1 - entrance_fraction`` of their segments so robots can walk in from outside.
    """
    horizontal = np.ones((rows + 1, cols), bool)
    vertical = np.ones((rows, cols + 1), bool)
    visited = np.zeros((rows, cols), bool)
    stack = [(int(rng.integers(rows)), int(rng.integers(cols)))]
    visited[stack[0]] = True
    while stack:
        r, c = stack[-1]
        options = [(dr, dc) for dr, dc in ((1, 0), (-1, 0), (0, 1), (0, -1))
                   if 0 <= r + dr < rows and 0 <= c + dc < cols and not visited[r + dr, c + dc]]
        if not options:
            stack.pop()
            continue
        dr, dc = options[rng.integers(len(options))]
        if dr:
            horizontal[max(r, r + dr), c] = False
        else:
            vertical[r, max(c, c + dc)] = False
        visited[r + dr, c + dc] = True
        stack.append((r + dr, c + dc))
    horizontal[1:-1] &= rng.random((rows - 1, cols)) >= loop_fraction
    vertical[:, 1:-1] &= rng.random((rows, cols - 1)) >= loop_fraction
    horizontal[[0, -1]] &= rng.random((2, cols)) >= entrance_fraction
    vertical[:, [0, -1]] &= rng.random((rows, 2)) >= entrance_fraction
    return horizontal, vertical


def _lattice_coords(f: Frame, rows: int, cols: int, cell: float) -> tuple[np.ndarray, np.ndarray]:
    """Vertex coordinates [ny, nx] in maze cells, 0 at the lower-left corner of a maze centred in ``f``."""
    return (f.x + cols * cell / 2) / cell, (f.y + rows * cell / 2) / cell


def maze(f: Frame, horizontal: np.ndarray, vertical: np.ndarray, cell: float, height: float,
         thickness: float) -> np.ndarray:
    """Draw maze walls (see :func:`maze_walls`) of ``height`` and ``thickness`` m, cells of ``cell`` m,
    centred in the frame; posts stand at every lattice corner so wall ends meet without gaps."""
    rows, cols = vertical.shape[0], horizontal.shape[1]
    u, v = _lattice_coords(f, rows, cols, cell)
    half_t = thickness / 2 / cell
    col, row = np.floor(u).astype(int), np.floor(v).astype(int)
    k_u, k_v = np.rint(u).astype(int), np.rint(v).astype(int)
    near_u, near_v = np.abs(u - k_u) <= half_t, np.abs(v - k_v) <= half_t
    inside_u, inside_v = (col >= 0) & (col < cols), (row >= 0) & (row < rows)
    on_k_u = (k_u >= 0) & (k_u <= cols)
    on_k_v = (k_v >= 0) & (k_v <= rows)
    wall = near_v & on_k_v & inside_u & horizontal[np.clip(k_v, 0, rows), np.clip(col, 0, cols - 1)]
    wall |= near_u & on_k_u & inside_v & vertical[np.clip(row, 0, rows - 1), np.clip(k_u, 0, cols)]
    wall |= near_u & near_v & on_k_u & on_k_v
    return np.where(wall, height, 0.0)


def maze_flights(f: Frame, step_heights: np.ndarray, along_x: np.ndarray, cell: float) -> np.ndarray:
    """Stair flights (two steps up, a landing, two down) filling maze cells along their corridor.

    step_heights: [rows, cols] metres, 0 where a cell has no flight; along_x: [rows, cols] bool, the
    flight rises along x (else along y). Treads and landing are a fifth of the cell each.
    """
    rows, cols = step_heights.shape
    u, v = _lattice_coords(f, rows, cols, cell)
    col, row = np.floor(u).astype(int), np.floor(v).astype(int)
    inside = (col >= 0) & (col < cols) & (row >= 0) & (row < rows)
    col, row = np.clip(col, 0, cols - 1), np.clip(row, 0, rows - 1)
    r = cell * np.where(along_x[row, col], np.abs(u - col - 0.5), np.abs(v - row - 0.5))
    tread = cell / 5
    return np.where(inside, staircase(r, 1.0, tread, 2, tread / 2) * step_heights[row, col], 0.0)


def straight_corridors(horizontal: np.ndarray, vertical: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Cells [rows, cols] bool that are straight corridors along x (walls below and above, open left and
    right) and along y (the transpose): where a stair flight fits between the walls."""
    along_x = horizontal[:-1] & horizontal[1:] & ~vertical[:, :-1] & ~vertical[:, 1:]
    along_y = vertical[:, :-1] & vertical[:, 1:] & ~horizontal[:-1] & ~horizontal[1:]
    return along_x, along_y


# --- randomised tiles: (rng, frame, ranges) -> heights [ny, nx] ----------------------------------------

TileFn = Callable[[np.random.Generator, Frame, ObstacleRanges], np.ndarray]


def uniform(rng: np.random.Generator, lo_hi) -> float:
    """A float drawn uniformly from the (lo, hi) pair ``lo_hi``."""
    return float(rng.uniform(*lo_hi))


# A ramp's flat top, metres either side of its centre line; a staircase's top is one tread.
_RAMP_TOP_HALF_M = 0.5


def _random_stairs(rng, ranges: ObstacleRanges, r: np.ndarray, half_run: float) -> np.ndarray:
    """Stairs of random step and tread rising towards r = 0, as many steps as fit in ``half_run`` m
    without rising above ``max_rise_m`` (at least one)."""
    step, tread = uniform(rng, ranges.step_height_m), uniform(rng, ranges.tread_m)
    n_fit = int((half_run - tread) // tread)
    n_steps = max(1, min(n_fit, int(round(ranges.max_rise_m / step, 6))))
    return staircase(r, step, tread, n_steps, tread)


def _random_ramp(rng, ranges: ObstacleRanges, r: np.ndarray, half_run: float) -> np.ndarray:
    """A ramp of random angle rising towards r = 0 within ``half_run`` m, at most ``max_rise_m`` high."""
    angle = np.deg2rad(uniform(rng, ranges.ramp_angle_deg))
    run = min(half_run - _RAMP_TOP_HALF_M, ranges.max_rise_m / np.tan(angle))
    return slope(r, angle, run, _RAMP_TOP_HALF_M)


def stairs_up_tile(rng, f, ranges):
    """A square staircase pyramid: stairs up from every side."""
    return _random_stairs(rng, ranges, square_distance(f.x, f.y), min(f.half_x, f.half_y))


def stairs_down_tile(rng, f, ranges):
    """A square stair pit: stairs down from every side."""
    return -_random_stairs(rng, ranges, square_distance(f.x, f.y), min(f.half_x, f.half_y))


def ramp_up_tile(rng, f, ranges):
    """A four-sided ramp pyramid with a flat top."""
    return _random_ramp(rng, ranges, square_distance(f.x, f.y), min(f.half_x, f.half_y))


def ramp_down_tile(rng, f, ranges):
    """A four-sided ramp pit with a flat bottom."""
    return -_random_ramp(rng, ranges, square_distance(f.x, f.y), min(f.half_x, f.half_y))


def flat_tile(rng, f, ranges):
    """Flat ground."""
    return np.zeros(f.shape)


def rough_tile(rng, f, ranges):
    """Rough ground of random amplitude and wavelength."""
    return rough(f, rng, uniform(rng, ranges.rough_amplitude_m), uniform(rng, ranges.rough_wavelength_m))


def walls_tile(rng, f, ranges):
    """One to three free-standing walls of random length, thickness, height, position and yaw."""
    heights = np.zeros(f.shape)
    for _ in range(int(rng.integers(1, 4))):
        centre = rng.uniform([-f.half_x, -f.half_y], [f.half_x, f.half_y]) / 2
        x, y = local(f, centre, rng.uniform(0, np.pi))
        heights = np.maximum(heights, box(x, y, uniform(rng, ranges.wall_length_m),
                                          uniform(rng, ranges.wall_thickness_m),
                                          uniform(rng, ranges.wall_height_m)))
    return heights


def door_tile(rng, f, ranges):
    """A wall across the tile, along x or y, with one door gap of random width and position."""
    x, y, half_len = (f.x, f.y, f.half_x) if rng.random() < 0.5 else (f.y, f.x, f.half_y)
    width = uniform(rng, ranges.door_width_m)
    door_centre = rng.uniform(-1, 1) * max(half_len - width / 2, 0.0)
    wall = box(x, y, np.inf, uniform(rng, ranges.wall_thickness_m), uniform(rng, ranges.wall_height_m))
    return np.where(np.abs(x - door_centre) <= width / 2, 0.0, wall)


def pillars_tile(rng, f, ranges):
    """Randomly placed square and round pillars of varied width and height."""
    heights = np.zeros(f.shape)
    for _ in range(int(rng.integers(ranges.pillars_per_tile[0], ranges.pillars_per_tile[1] + 1))):
        x, y = local(f, rng.uniform([-f.half_x, -f.half_y], [f.half_x, f.half_y]))
        width, height = uniform(rng, ranges.pillar_width_m), uniform(rng, ranges.pillar_height_m)
        heights = np.maximum(heights, pillar(x, y, width, height, rng.random() < 0.5))
    return heights


def stairs_flight_tile(rng, f, ranges, width: float = np.inf):
    """A straight flight up to a landing and down again along x, ``width`` m across (default: the whole
    tile): a hump of stairs."""
    return _random_stairs(rng, ranges, strip_distance(f.x, f.y, width), f.half_x)


def ramp_flight_tile(rng, f, ranges, width: float = np.inf):
    """A ramp up to a landing and down again along x, ``width`` m across (default: the whole tile)."""
    return _random_ramp(rng, ranges, strip_distance(f.x, f.y, width), f.half_x)


def _lattice(rng, f, ranges, size):
    """Centres (patch metres) of a regular lattice of obstacles of ``size`` m with a random gap."""
    pitch = size + uniform(rng, ranges.pattern_spacing_m)
    xs = np.arange(-f.half_x + pitch / 2, f.half_x - size / 2 + 1e-9, pitch)
    ys = np.arange(-f.half_y + pitch / 2, f.half_y - size / 2 + 1e-9, pitch)
    return [(cx, cy) for cx in xs for cy in ys]


def wall_rows_tile(rng, f, ranges):
    """Parallel walls at a regular spacing (corridors), along x or y."""
    thickness, height = uniform(rng, ranges.wall_thickness_m), uniform(rng, ranges.wall_height_m)
    pitch = thickness + uniform(rng, ranges.pattern_spacing_m)
    across, half = (f.y, f.half_y) if rng.random() < 0.5 else (f.x, f.half_x)
    phase = np.mod(across + half - pitch / 2, pitch) - pitch / 2
    return np.where(np.abs(phase) <= thickness / 2, height, 0.0)


def box_grid_tile(rng, f, ranges):
    """A regular grid of equal boxes of random size and height."""
    size, height = uniform(rng, ranges.box_size_m), uniform(rng, ranges.box_height_m)
    heights = np.zeros(f.shape)
    for centre in _lattice(rng, f, ranges, size):
        heights = np.maximum(heights, box(*local(f, centre), size, size, height))
    return heights


def pillar_grid_tile(rng, f, ranges):
    """A regular grid of equal pillars (square or round) of random width and height."""
    width, height = uniform(rng, ranges.pillar_width_m), uniform(rng, ranges.pillar_height_m)
    round_ = rng.random() < 0.5
    heights = np.zeros(f.shape)
    for centre in _lattice(rng, f, ranges, width):
        heights = np.maximum(heights, pillar(*local(f, centre), width, height, round_))
    return heights


def pillars_on_surface_tile(rng, f, ranges):
    """Pillars standing on flat, rough or sloped ground (the pillar segment of the training world)."""
    surface = (flat_tile, rough_tile, ramp_up_tile)[rng.integers(3)](rng, f, ranges)
    return surface + pillars_tile(rng, f, ranges)


def maze_tile(rng, f, ranges, cell: float = 1.25, height: float = 3.0, thickness: float = 0.1,
              step_height_m: tuple[float, float] | None = None, flight_fraction: float = 0.3):
    """A maze filling the patch; with ``step_height_m`` set, ``flight_fraction`` of its straight
    corridor cells hold a stair flight (up, landing, down; steps drawn from ``step_height_m``)."""
    rows, cols = int(2 * f.half_y // cell), int(2 * f.half_x // cell)
    horizontal, vertical = maze_walls(rng, rows, cols)
    heights = maze(f, horizontal, vertical, cell, height, thickness)
    if step_height_m is None:
        return heights
    along_x, along_y = straight_corridors(horizontal, vertical)
    has_flight = (along_x | along_y) & (rng.random(along_x.shape) < flight_fraction)
    steps = np.where(has_flight, rng.uniform(*step_height_m, along_x.shape), 0.0)
    return np.maximum(heights, maze_flights(f, steps, along_x, cell))
