"""Small synthetic datasets with known dynamics, for tests and for trying the trainer without a simulator.

Targets are produced by actual simple dynamics with the same SE(2) integration as the models:
- `half_command_windows`: the robot achieves half of every commanded twist.
- `wall_windows`: the robot tracks its commands; some windows have a wall across the height scan, and the
  window fails from the step whose path reaches the wall, with the pose frozen where it touched.
"""

import jax.numpy as jnp
import numpy as np

from fdm_jax.geometry import integrate_velocities
from fdm_jax.models.fdm import FDMConfig
from fdm_jax.models.integrate import PREDICTION_DT_S
from fdm_jax.train.augment import NO_HIT, ScanGeometry

HISTORY_STEPS = 10
HORIZON = 10
HISTORY_DT_S = 0.05

# The FDM's architecture with narrow layers: for mechanics tests, where learning quality does not matter.
SMALL_FDM_CONFIG = FDMConfig(
    history_hidden=16, cnn_channels=(4, 8, 8, 16), action_features=8, bottleneck_features=(8, 4),
    forecast_hidden=16, state_head_features=(32, 16), collision_head_features=(16,),
)


class InMemoryDataset:
    """Windows held as a dict of numpy arrays [n, ...]; the dataset interface of `fdm_jax.data`."""

    def __init__(self, arrays: dict, metadata: dict):
        sizes = {key: len(value) for key, value in arrays.items()}
        if len(set(sizes.values())) != 1:
            raise ValueError(f"fields have different numbers of windows: {sizes}")
        self.arrays = arrays
        self.metadata = metadata

    def __len__(self) -> int:
        return len(next(iter(self.arrays.values())))

    def column(self, name: str) -> np.ndarray:
        return self.arrays[name]

    def __getitem__(self, idx) -> dict:
        return {key: value[idx] for key, value in self.arrays.items()}


def _time_correlated_commands(rng: np.random.Generator, n: int, low, high) -> np.ndarray:
    """[n, HORIZON, 3] linear time-correlated commands a_{t+1} = beta a_t + (1 - beta) a_rand (appendix)."""
    low, high = np.asarray(low, np.float32), np.asarray(high, np.float32)
    beta = rng.uniform(0.5, 1.0, (n, 1))
    command = rng.uniform(low, high, (n, 3))
    steps = []
    for _ in range(HORIZON):
        command = beta * command + (1.0 - beta) * rng.uniform(low, high, (n, 3))
        steps.append(command)
    return np.stack(steps, axis=1).astype(np.float32)


def _history(rng: np.random.Generator, base_vel: np.ndarray, proprio_dim: int) -> dict:
    """History fields for a robot that moved with base twist base_vel [n, 3] during the last 0.5 s."""
    n = len(base_vel)
    held = np.repeat(base_vel[:, None], HISTORY_STEPS, axis=1)
    # Poses relative to the newest one: the robot came from behind along its current twist.
    age_s = HISTORY_DT_S * np.arange(HISTORY_STEPS - 1, -1, -1, dtype=np.float32)
    yaw = -held[..., 2] * age_s
    state = np.zeros((n, HISTORY_STEPS, 5), np.float32)
    state[..., 0] = -held[..., 0] * age_s
    state[..., 1] = -held[..., 1] * age_s
    state[..., 2], state[..., 3] = np.sin(yaw), np.cos(yaw)
    state[..., 4] = rng.uniform(0.0, 5.0, (n, HISTORY_STEPS))
    proprio = rng.normal(0.0, 0.3, (n, HISTORY_STEPS, proprio_dim)).astype(np.float32)
    proprio[..., 3:6] = (0.0, 0.0, -1.0)  # projected gravity on flat ground
    proprio[..., 6:8] = held[..., :2]
    proprio[..., 11] = held[..., 2]
    base_vel6 = np.zeros((n, HISTORY_STEPS, 6), np.float32)
    base_vel6[..., :2], base_vel6[..., 5] = held[..., :2], held[..., 2]
    return {"history_state": state, "history_proprio": proprio, "history_base_vel": base_vel6}


def _windows(history: dict, scan, commands, future_pose, future_failure) -> dict:
    n = len(commands)
    return {
        **history,
        "height_scan": scan.astype(np.float32),
        "lidar": np.ones((n, 360), np.float32),
        "commands": commands,
        "future_pose": np.asarray(future_pose, np.float32),
        "future_failure": future_failure.astype(bool),
    }


def half_command_windows(n: int, seed: int, proprio_dim: int = 60, platform: str = "quadruped") -> InMemoryDataset:
    """Flat ground; the achieved twist is half the command at every step, so constant velocity overshoots."""
    rng = np.random.default_rng(seed)
    commands = _time_correlated_commands(rng, n, (-0.1, -0.4, -1.0), (1.5, 0.4, 1.0))
    history = _history(rng, 0.5 * commands[:, 0], proprio_dim)
    history["history_proprio"][:, :, :3] = commands[:, :1]
    scan = rng.uniform(-0.02, 0.02, (n,) + ScanGeometry().shape)
    future_pose = integrate_velocities(jnp.asarray(0.5 * commands), PREDICTION_DT_S)
    arrays = _windows(history, scan, commands, future_pose, np.zeros((n, HORIZON), bool))
    return InMemoryDataset(arrays, {"platform": platform, "source": "synthetic half_command", "seed": seed})


def _path_points(pose: np.ndarray, substeps: int) -> np.ndarray:
    """[n, HORIZON, substeps, 2] points on the straight segment of every step (the integration moves each
    step in a straight line), from just after the step's start to its end."""
    ends = pose[..., :2]
    starts = np.concatenate([np.zeros_like(ends[:, :1]), ends[:, :-1]], axis=1)
    fraction = np.arange(1, substeps + 1, dtype=np.float32) / substeps
    return starts[:, :, None] + fraction[:, None] * (ends - starts)[:, :, None]


def wall_windows(
    n: int,
    seed: int,
    proprio_dim: int = 60,
    platform: str = "quadruped",
    wall_share: float = 0.6,
    wall_x_m: tuple[float, float] = (1.0, 2.5),
    forward_speed: tuple[float, float] = (0.3, 1.5),
    body_half_length_m: float = 0.5,
) -> InMemoryDataset:
    """Perfect tracking of forward commands (vx in `forward_speed`, m/s); a wall (0.2 m thick, across the whole
    scan, taller than the scan range) at x in `wall_x_m` in `wall_share` of the windows. A window fails from
    the first step whose path brings the body front (x + body_half_length_m) to the wall; pose and label are
    frozen from there. With the default ranges most walls are reached, so failure follows the visible wall."""
    rng = np.random.default_rng(seed)
    geo = ScanGeometry()
    commands = _time_correlated_commands(rng, n, (forward_speed[0], -0.05, -0.3), (forward_speed[1], 0.05, 0.3))
    history = _history(rng, commands[:, 0], proprio_dim)
    history["history_proprio"][:, :, :3] = commands[:, :1]
    pose = np.asarray(integrate_velocities(jnp.asarray(commands), PREDICTION_DT_S))

    has_wall = rng.uniform(size=n) < wall_share
    wall_x = np.where(has_wall, rng.uniform(*wall_x_m, n), np.inf)
    cell_x = geo.cell_xy()[..., 0]
    scan = rng.uniform(-0.02, 0.02, (n,) + geo.shape)
    in_wall = (cell_x[None] >= wall_x[:, None, None] - 1e-6) & (cell_x[None] < wall_x[:, None, None] + 0.2)
    scan = np.where(in_wall, NO_HIT, scan)

    substeps = 10
    points = _path_points(pose, substeps)
    touching = points[..., 0] + body_half_length_m >= wall_x[:, None, None]
    touched_step = touching.any(axis=2)
    failure = np.cumsum(touched_step, axis=1) > 0
    first_step = np.argmax(touched_step, axis=1)
    first_sub = np.argmax(touching[np.arange(n), first_step], axis=1)
    contact_xy = points[np.arange(n), first_step, first_sub]
    yaw_end = np.cumsum(commands[..., 2] * PREDICTION_DT_S, axis=1)
    yaw_start = np.concatenate([np.zeros((n, 1)), yaw_end[:, :-1]], axis=1)
    fraction = (first_sub + 1) / substeps
    contact_yaw = yaw_start[np.arange(n), first_step] + fraction * (
        yaw_end[np.arange(n), first_step] - yaw_start[np.arange(n), first_step]
    )
    frozen = np.concatenate([contact_xy, np.sin(contact_yaw)[:, None], np.cos(contact_yaw)[:, None]], axis=-1)
    future_pose = np.where(failure[..., None], frozen[:, None], pose)
    arrays = _windows(history, scan, commands, future_pose, failure)
    return InMemoryDataset(arrays, {"platform": platform, "source": "synthetic wall", "seed": seed})
