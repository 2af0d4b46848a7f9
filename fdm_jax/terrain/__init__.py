"""Seeded height-grid terrain: training and test worlds, planning worlds, spawn sampling.

May import: the core modules (fdm_jax.io, blocks, geometry, perf). Plain numpy; the first layer above them.
"""

from fdm_jax.terrain.grid import HeightGrid, World, height_at
from fdm_jax.terrain.spawn import SpawnConfig, sample_spawns, traversable_mask
from fdm_jax.terrain.tiles import ObstacleRanges
from fdm_jax.terrain.worlds import (
    SEGMENTS,
    WORLD_NAMES,
    CurriculumTerrain,
    NavTiles,
    WorldConfig,
    build_nav_world,
    build_world,
    curriculum_spawns,
    train_segment_map,
)

__all__ = [
    "HeightGrid", "World", "height_at", "SpawnConfig", "sample_spawns", "traversable_mask", "ObstacleRanges",
    "SEGMENTS", "WORLD_NAMES", "CurriculumTerrain", "NavTiles", "WorldConfig", "build_nav_world", "build_world", "curriculum_spawns",
    "train_segment_map",
]
