"""The planner's observation, online: the same fields a training window holds, from a robot's recent records.

A closed loop keeps, per robot, a history buffer: the env's `TickRecord`s of the last
`history_ticks + 1` control ticks (19 by default), oldest first. From it `observation_from_history`
computes what a dataset window holds at its t0 (history_state, history_proprio, history_base_vel through
`fdm_jax.data.windows.history_features`, the one definition both use; height_scan and lidar at the newest
pose), so a model plans on exactly the inputs it was trained on.

Every function here is for one robot and pure JAX (vmap over robots, use inside jit and scan), but for
`standing_observation`, which asks a `Simulator` on the host for the observation of a robot at rest: a
planner's input without a closed loop, a collection or a dataset.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from fdm_jax.data import windows
from fdm_jax.geometry import pose_in_frame
from fdm_jax.robots import sensors
from fdm_jax.sim.env import TickRecord
from fdm_jax.sim.rollout import Simulator
from fdm_jax.terrain.grid import HeightGrid


@dataclasses.dataclass(frozen=True)
class ObservationConfig:
    """window: the history layout (as the training windows); height_scan, lidar: the sensors."""

    window: windows.WindowConfig = windows.WindowConfig()
    height_scan: sensors.HeightScanConfig = sensors.HeightScanConfig()
    lidar: sensors.LidarConfig = sensors.LidarConfig()

    @property
    def buffer_ticks(self) -> int:
        """Records a history buffer holds."""
        return self.window.history_ticks + 1


def init_history(record: TickRecord, cfg: ObservationConfig = ObservationConfig()) -> TickRecord:
    """A history buffer [S, ...] filled with one record: a robot standing still before its first tick."""
    return jax.tree.map(lambda x: jnp.broadcast_to(x, (cfg.buffer_ticks,) + jnp.shape(x)), record)


def push_record(history: TickRecord, record: TickRecord) -> TickRecord:
    """The buffer one tick on: the oldest record dropped, `record` appended as the newest."""
    return jax.tree.map(lambda h, r: jnp.concatenate([h[1:], r[None]], axis=0), history, record)


def observation_from_history(history: TickRecord, grid: HeightGrid,
                             cfg: ObservationConfig = ObservationConfig()) -> dict[str, jnp.ndarray]:
    """One robot's observation at its newest record.

    Args:
      history: TickRecord with leaves [S, ...], the last S = cfg.buffer_ticks records, oldest first.
      grid: the world's height grid (the sensors read it).

    Returns:
      history_state [10, 5], history_proprio [10, P], history_base_vel [10, 6] (see
      `windows.history_features`); height_scan [60, 46] and lidar [360] at the newest pose. Under jit a
      field no model reads (the lidar, for the FDM) is not computed.
    """
    observation = windows.history_features(
        {name: getattr(history, name) for name in windows.HISTORY_FIELDS}, cfg.window)
    pos_world, yaw = history.pos_world[-1], history.yaw[-1]
    observation["height_scan"] = sensors.height_scan(grid, pos_world, yaw, cfg.height_scan)
    observation["lidar"] = sensors.lidar(grid, pos_world, yaw, cfg.lidar)
    return observation


def standing_observation(sim: Simulator, xy, yaw: float,
                         cfg: ObservationConfig = ObservationConfig()) -> dict[str, jnp.ndarray]:
    """The observation of one robot standing at rest on sim's world at xy [2] world m with heading yaw rad:
    what a closed loop's first planning call sees there (the history buffer filled with the standing
    record). Fields and shapes as `observation_from_history`."""
    _, state = sim.initial(*sim.standing(np.reshape(xy, (1, 2)), np.reshape(yaw, (1,))))
    record = jax.tree.map(lambda x: x[0], state.record)
    return observation_from_history(init_history(record, cfg), sim.grid, cfg)


def goal_in_robot_frame(goal_xy_world: jnp.ndarray, record: TickRecord) -> jnp.ndarray:
    """goal_xy_world [2] m -> [2] m in the base frame of `record`'s pose (the planner's goal frame)."""
    return pose_in_frame(goal_xy_world, jnp.zeros(()), record.pos_world[:2], record.yaw)[:2]
