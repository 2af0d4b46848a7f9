"""The heuristic baseline planner's model: constant velocity on a geometric traversability map.

The map comes from the robot's own height scan (docs/reference.md, Baselines: slope and step filters, after
Wellhausen and Hutter): a cell is untraversable where the terrain's slope (a plane fitted over a window)
or its step height (max - min over a window) is too large, or where the scan has no hit. A predicted step
"fails" (failure_prob 1) when any sample of the robot's footprint at that pose lies on an untraversable
cell, so the planner's risk term charges its usual penalty. Footprint samples outside the scan are unknown
and treated as traversable: the scan reaches 4 m ahead, a 5 s candidate up to 5 m.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from fdm_jax.geometry import integrate_velocities
from fdm_jax.models.integrate import PREDICTION_DT_S
from fdm_jax.plan.model import PlanningModel
from fdm_jax.plan.mppi import MPPIConfig
from fdm_jax.robots.sensors import HeightScanConfig

# Paper appendix (planning baselines): the heuristic keeps our reward but 4 neighbours instead of 3, a wider
# safety margin for the less accurate constant-velocity rollouts.
HEURISTIC_NEIGHBOURS = 4


@dataclasses.dataclass(frozen=True)
class TraversabilityConfig:
    """Geometric filters and the footprint.

    max_slope_rad: steepest traversable slope; slope_window: odd cell count of the plane fit's square.
    max_step_m: largest traversable height difference within a step_window x step_window square of cells.
    footprint_length, footprint_width: m, the rectangle (base frame, centred on the base) checked at
      every predicted pose, sampled more densely than the scan's cells so that no cell slips between samples.
    scan: the height scan's layout (rows = y, cols = x) and its no-hit value.
    """

    max_slope_rad: float = 0.52  # 30 deg
    slope_window: int = 5
    max_step_m: float = 0.25
    step_window: int = 3
    footprint_length: float = 0.8
    footprint_width: float = 0.5
    dt_s: float = PREDICTION_DT_S
    scan: HeightScanConfig = HeightScanConfig()

    def __post_init__(self):
        for name in ("slope_window", "step_window"):
            size = getattr(self, name)
            if size < 2 or size % 2 == 0:
                raise ValueError(f"TraversabilityConfig.{name} = {size}: use an odd number of cells >= 3")
        if min(self.footprint_length, self.footprint_width) <= 0:
            raise ValueError("TraversabilityConfig.footprint_length and footprint_width must be positive (metres)")


def slope(height_scan: jnp.ndarray, cfg: TraversabilityConfig) -> jnp.ndarray:
    """[rows, cols] heights, m -> [rows, cols] slope angle, rad, of the least-squares plane over a window."""
    half = cfg.slope_window // 2
    offsets = np.arange(-half, half + 1, dtype=np.float32)
    # For a plane fitted over a square of cells, the x slope is sum(u h) / (n * sum(u^2) * res), u the column
    # offset (and likewise for y): a correlation with a ramp kernel.
    ramp = np.tile(offsets, (cfg.slope_window, 1)) / (cfg.slope_window * np.sum(offsets**2) * cfg.scan.resolution)
    # Odd reflection continues a plane across the border exactly, so border cells keep their true slope.
    padded = jnp.pad(height_scan, half, mode="reflect", reflect_type="odd")
    grad_x = jax.scipy.signal.correlate2d(padded, jnp.asarray(ramp), mode="valid")
    grad_y = jax.scipy.signal.correlate2d(padded, jnp.asarray(ramp.T), mode="valid")
    return jnp.arctan(jnp.hypot(grad_x, grad_y))


def step_height(height_scan: jnp.ndarray, cfg: TraversabilityConfig) -> jnp.ndarray:
    """[rows, cols] heights, m -> [rows, cols] max - min over a step_window square around each cell, m."""
    # Edge values continue the terrain at the border instead of inventing a step there.
    padded = jnp.pad(height_scan, cfg.step_window // 2, mode="edge")
    window = (cfg.step_window, cfg.step_window)

    def pool(op, init):
        return jax.lax.reduce_window(padded, init, op, window, (1, 1), "VALID")

    return pool(jax.lax.max, -jnp.inf) - pool(jax.lax.min, jnp.inf)


def untraversable_cells(height_scan: jnp.ndarray, cfg: TraversabilityConfig) -> jnp.ndarray:
    """[rows, cols] height scan (terrain z + 0.5 - base z, no hit = 1.5) -> [rows, cols] bool."""
    unknown = height_scan >= cfg.scan.no_hit
    too_steep = slope(height_scan, cfg) > cfg.max_slope_rad
    too_high = step_height(height_scan, cfg) > cfg.max_step_m
    return unknown | too_steep | too_high


def footprint_points(cfg: TraversabilityConfig) -> np.ndarray:
    """[P, 2] sample points (x, y) of the footprint rectangle, m, base frame."""
    def samples(extent):
        # Spacing strictly below the cell size: every cell the rectangle covers holds a sample.
        return np.linspace(-extent / 2, extent / 2, int(extent / cfg.scan.resolution) + 2)

    x, y = samples(cfg.footprint_length), samples(cfg.footprint_width)
    xx, yy = np.meshgrid(x, y, indexing="ij")
    return np.stack([xx.ravel(), yy.ravel()], axis=-1).astype(np.float32)


def footprint_on_untraversable(
    untraversable: jnp.ndarray, pose: jnp.ndarray, cfg: TraversabilityConfig
) -> jnp.ndarray:
    """Whether the footprint touches an untraversable cell at each pose.

    Args:
      untraversable: [rows, cols] bool map in the scan frame (rows = y, cols = x, see HeightScanConfig).
      pose: [..., 4] (x, y, sin yaw, cos yaw), robot frame at t0 (the scan's frame).

    Returns:
      [...] bool.
    """
    points = jnp.asarray(footprint_points(cfg))
    sin, cos = pose[..., 2:3], pose[..., 3:4]
    x = pose[..., 0:1] + cos * points[:, 0] - sin * points[:, 1]
    y = pose[..., 1:2] + sin * points[:, 0] + cos * points[:, 1]
    res = cfg.scan.resolution
    col = jnp.round((x - cfg.scan.x_range[0]) / res).astype(jnp.int32)
    row = jnp.round((y - cfg.scan.y_range[0]) / res).astype(jnp.int32)
    rows, cols = untraversable.shape
    inside = (row >= 0) & (row < rows) & (col >= 0) & (col < cols)
    hit = untraversable[jnp.clip(row, 0, rows - 1), jnp.clip(col, 0, cols - 1)]
    return jnp.any(inside & hit, axis=-1)


def heuristic_model(cfg: TraversabilityConfig = TraversabilityConfig()) -> PlanningModel:
    """The baseline as a planning model: encode = the untraversable map, forecast = constant velocity."""

    def encode(params, observation):
        return untraversable_cells(observation["height_scan"], cfg)

    def forecast(params, untraversable, commands):
        pose = integrate_velocities(commands, cfg.dt_s)
        return pose, footprint_on_untraversable(untraversable, pose, cfg).astype(commands.dtype)

    return PlanningModel(encode=encode, forecast=forecast, inputs={"height_scan": cfg.scan.shape}, name="heuristic")


def heuristic_mppi_config(base: MPPIConfig = MPPIConfig()) -> MPPIConfig:
    """The planner settings the paper used with the heuristic: ours with 4 risk neighbours."""
    return dataclasses.replace(base, rewards=dataclasses.replace(base.rewards, neighbours=HEURISTIC_NEIGHBOURS))
