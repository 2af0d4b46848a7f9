"""Where robots may be spawned: flat ground at base level, clear of obstacles, away from the world's edge."""

from __future__ import annotations

import dataclasses

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

from fdm_jax.terrain.grid import World


@dataclasses.dataclass(frozen=True)
class SpawnConfig:
    """What makes a grid vertex a spawn point.

    footprint_half_m: half side of the square around the vertex that must be flat. 0.5 m holds the
        quadruped's feet (about 1.0 x 0.6 m) and the wheeled robot at any yaw up to a few cm at the
        corners, and still fits between maze walls (1.25 m cells).
    max_height_range_m: largest height difference allowed within that square.
    ground_tolerance_m: a spawn lies within this of the ground level 0, so robots never start on top of
        a box, a pyramid or a wall.
    edge_margin_m: a spawn lies at least this far from the world's edge; a robot walking for 60 s at up
        to 1.5 m/s may still leave the field, which ends its episode (not a failure).
    """

    footprint_half_m: float = 0.5
    max_height_range_m: float = 0.03
    ground_tolerance_m: float = 0.03
    edge_margin_m: float = 6.0


def _window_extreme(heights: np.ndarray, half_cells: int, reduce) -> np.ndarray:
    """``reduce`` (np.max or np.min) over the (2 h + 1)^2 square around each vertex; separable, edge-padded."""
    out = heights
    for axis in (0, 1):
        pad = [(0, 0), (0, 0)]
        pad[axis] = (half_cells, half_cells)
        windows = sliding_window_view(np.pad(out, pad, mode="edge"), 2 * half_cells + 1, axis=axis)
        out = reduce(windows, axis=-1)
    return out


def traversable_mask(heights: np.ndarray, resolution: float, config: SpawnConfig = SpawnConfig()) -> np.ndarray:
    """Vertices [ny, nx] bool where a robot may be spawned (see :class:`SpawnConfig`).

    heights: [ny, nx] metres, row = y, column = x; resolution: vertex spacing, metres.
    """
    half_cells = int(np.ceil(config.footprint_half_m / resolution))
    local_range = _window_extreme(heights, half_cells, np.max) - _window_extreme(heights, half_cells, np.min)
    mask = (local_range <= config.max_height_range_m) & (np.abs(heights) <= config.ground_tolerance_m)
    margin = int(np.ceil(config.edge_margin_m / resolution))
    inside = np.zeros_like(mask)
    inside[margin:heights.shape[0] - margin, margin:heights.shape[1] - margin] = True
    return mask & inside


def sample_spawns(world: World, rng_or_seed: np.random.Generator | int, n: int) -> tuple[np.ndarray, np.ndarray]:
    """``n`` spawn poses on the world's traversable vertices, with uniformly random yaw.

    Returns (xy_world [n, 2] metres, yaw [n] radians in [-pi, pi)). Vertices are drawn without
    replacement while there are enough of them. The same seed (or generator state) gives the same poses.
    """
    if not isinstance(n, (int, np.integer)) or n <= 0:
        raise ValueError(f"sample_spawns: n must be a positive integer, got {n!r}")
    candidates = np.flatnonzero(world.traversable)
    if candidates.size == 0:
        raise ValueError(f"world {world.name!r} (seed {world.seed}) has no traversable cells to spawn on; "
                         "enlarge the world or relax its SpawnConfig")
    rng = np.random.default_rng(rng_or_seed)
    picked = rng.choice(candidates, size=n, replace=n > candidates.size)
    rows, cols = np.unravel_index(picked, world.traversable.shape)
    xy = np.stack([world.origin[0] + cols * world.resolution, world.origin[1] + rows * world.resolution], -1)
    yaw = rng.uniform(-np.pi, np.pi, n)
    return xy.astype(np.float32), yaw.astype(np.float32)
