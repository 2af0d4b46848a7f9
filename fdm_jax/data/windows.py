"""Training windows cut from simulated trajectories.

A window starts at a control tick t0 on a command boundary (t0 % 25 == 0) and holds:
- the history: `history_len` records at a stride of `history_stride` ticks ending at t0
  (ticks t0 - stride * (history_len - 1 - k));
- the future: `future_len` prediction steps of one command hold each (ticks t0 + 25 k, k = 1..10),
  with the command held during each step, the pose at its end in the heading (SE(2), yaw only) frame
  at t0 and the failure label, both frozen from the episode's failure on;
- the height scan and lidar at t0 (computed from the world grid, see `sense_windows`).

Selection (the paper's data sampling): random eligible starts, plus every window starting 2..9
prediction steps before a failure, then windows that move less than 1 m capped at 10 % of the total.
An env slot may hold several episodes (`episode`, counted by the rollout's respawns); a window lies
within one.

Trajectories are dicts of numpy arrays [envs, T, ...] as `fdm_jax.sim.rollout.Simulator.run` returns them;
record t is the state at time t * dt.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Mapping

import jax
import jax.numpy as jnp
import numpy as np

from fdm_jax.geometry import pose_in_frame
from fdm_jax.robots import sensors
from fdm_jax.terrain.grid import HeightGrid


@dataclasses.dataclass(frozen=True)
class WindowConfig:
    """How windows are cut and selected (docs/reference.md, Timing and Loss and training: samples).

    dt: control tick, s. history_stride: ticks between history steps (0.04 s, the nearest the 50 Hz
    tick allows to the paper's 0.05 s). future_stride: ticks per prediction step, which is also the
    command hold (0.5 s). windows_per_env_s: random windows drawn per simulated env-second.
    failure_lead_steps: (first, last) prediction steps before a failure at which extra windows start.
    min_displacement: m; windows whose final position is nearer than this to the start are "short"
    and make at most max_short_fraction of the selected windows.
    """

    dt: float = 0.02
    history_len: int = 10
    history_stride: int = 2
    future_len: int = 10
    future_stride: int = 25
    windows_per_env_s: float = 0.4
    failure_lead_steps: tuple[int, int] = (2, 9)
    min_displacement: float = 1.0
    max_short_fraction: float = 0.1

    @property
    def history_ticks(self) -> int:
        """Ticks from the oldest history record to t0."""
        return (self.history_len - 1) * self.history_stride

    @property
    def horizon_ticks(self) -> int:
        """Ticks from t0 to the last prediction step."""
        return self.future_len * self.future_stride

    @property
    def first_start(self) -> int:
        """The earliest command boundary with a full history."""
        return -(-self.history_ticks // self.future_stride) * self.future_stride

    @property
    def min_records(self) -> int:
        """The fewest records a trajectory needs to hold one window."""
        return self.first_start + self.horizon_ticks + 1


def episodes_of(traj: Mapping[str, np.ndarray]) -> np.ndarray:
    """[envs, T] int episode counter of each record (zeros for trajectories without respawns)."""
    episode = traj.get("episode")
    return np.zeros(traj["failed"].shape, np.int32) if episode is None else np.asarray(episode)


def episode_failure_tick(failed: np.ndarray, episode: np.ndarray) -> np.ndarray:
    """failed, episode [envs, T] -> [envs, T] int: for each record, the first failed tick of its episode
    (T where that episode never fails).

    Episodes are contiguous runs of one env's records, so in the env-major flattening each is one segment.
    """
    n_envs, n_ticks = failed.shape
    flat_episode = episode.ravel()
    starts = np.ones(failed.size, bool)
    starts[1:] = flat_episode[1:] != flat_episode[:-1]
    starts[::n_ticks] = True
    segments = np.flatnonzero(starts)
    ticks = np.broadcast_to(np.arange(n_ticks), failed.shape).ravel()
    first = np.minimum.reduceat(np.where(failed.ravel(), ticks, n_ticks), segments)
    return np.repeat(first, np.diff(np.append(segments, failed.size))).reshape(failed.shape)


def episode_counts(traj: Mapping[str, np.ndarray]) -> dict[str, int]:
    """How the episodes in a batch's records ended: {"episodes", "failed_episodes", "ended_episodes" (left
    the world or blew up), "unstable_episodes" (of those, the physics blew up)}.

    An episode that runs to the end of the rollout counts as neither failed nor ended.
    """
    failed, valid, episode = traj["failed"], traj["valid"], episodes_of(traj)
    last = np.ones(failed.shape, bool)
    last[:, :-1] = episode[:, 1:] != episode[:, :-1]
    ended = last & ~failed & ~valid
    return {"episodes": int(last.sum()), "failed_episodes": int((last & failed).sum()),
            "ended_episodes": int(ended.sum()), "unstable_episodes": int((ended & traj["unstable"]).sum())}


def eligible_starts(failed: np.ndarray, valid: np.ndarray, episode: np.ndarray, cfg: WindowConfig) -> np.ndarray:
    """[envs, T] bool: ticks at which a window may start.

    A start lies on a command boundary, has its full history in its own episode, is not failed, its
    horizon ends within the rollout (its commands are known), and that horizon is covered: the episode
    fails before the horizon ends (the labels freeze there), or the horizon ends in the same episode
    while the env is still valid (an env that leaves the world is invalid from then on). No window
    spans a respawn.
    """
    n_envs, n_ticks = failed.shape
    ticks = np.arange(n_ticks)
    fail_tick = episode_failure_tick(failed, episode)
    on_grid = (ticks % cfg.future_stride == 0) & (ticks >= cfg.first_start)
    history_start = np.clip(ticks - cfg.history_ticks, 0, None)
    same_history = episode[:, history_start] == episode
    end = ticks + cfg.horizon_ticks
    in_range = end <= n_ticks - 1
    end_ok = np.zeros((n_envs, n_ticks), bool)
    end_ok[:, in_range] = valid[:, end[in_range]] & (episode[:, end[in_range]] == episode[:, in_range])
    fails_in_horizon = (fail_tick < n_ticks) & (fail_tick <= end[None, :])
    not_failed = ticks[None, :] < fail_tick
    return (on_grid & in_range)[None, :] & same_history & not_failed & (fails_in_horizon | end_ok)


def random_starts(eligible: np.ndarray, n_windows: int, rng: np.random.Generator) -> np.ndarray:
    """Up to n_windows distinct eligible starts drawn uniformly: flat indices into [envs, T]."""
    candidates = np.flatnonzero(eligible)
    n = min(n_windows, candidates.size)
    return np.sort(rng.choice(candidates, size=n, replace=False))


def failure_starts(fail_tick: np.ndarray, eligible: np.ndarray, cfg: WindowConfig) -> np.ndarray:
    """Eligible starts 2..9 prediction steps before their episode's failure (`episode_failure_tick`):
    flat indices into [envs, T]."""
    n_ticks = fail_tick.shape[1]
    first, last = cfg.failure_lead_steps
    lead = fail_tick - np.arange(n_ticks)[None, :]
    near = (lead >= first * cfg.future_stride) & (lead <= last * cfg.future_stride) & (fail_tick < n_ticks)
    return np.flatnonzero(near & eligible)


def cap_short_windows(displacement: np.ndarray, cfg: WindowConfig, rng: np.random.Generator) -> np.ndarray:
    """[M] bool mask keeping every long window and at most max_short_fraction short ones overall.

    displacement: [M] metres from the start to the final prediction step. With L long windows at most
    floor(f L / (1 - f)) short ones are kept, so they make at most a fraction f of what is kept.
    """
    short = displacement < cfg.min_displacement
    n_long = int((~short).sum())
    f = cfg.max_short_fraction
    max_short = int(np.floor(f * n_long / (1.0 - f) + 1e-9))  # 0.1 * 9 / 0.9 is a hair below 1
    short_idx = np.flatnonzero(short)
    keep = ~short
    keep[rng.permutation(short_idx)[:max_short]] = True
    return keep


def select_windows(traj: dict[str, np.ndarray], cfg: WindowConfig,
                   rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Window starts for one batch of envs: (env [M] int, t0 [M] int), sorted by (env, t0).

    Random starts (windows_per_env_s per simulated env-second) joined with the pre-failure starts,
    deduplicated, then short windows capped (`cap_short_windows`).
    """
    failed, valid, episode = traj["failed"], traj["valid"], episodes_of(traj)
    n_envs, n_ticks = failed.shape
    eligible = eligible_starts(failed, valid, episode, cfg)
    fail_tick = episode_failure_tick(failed, episode)
    n_random = int(round(cfg.windows_per_env_s * n_envs * (n_ticks - 1) * cfg.dt))
    flat = np.union1d(random_starts(eligible, n_random, rng), failure_starts(fail_tick, eligible, cfg))
    env, t0 = np.unravel_index(flat, (n_envs, n_ticks))
    end = np.minimum(t0 + cfg.horizon_ticks, fail_tick[env, t0])
    xy = traj["pos_world"][..., :2]
    displacement = np.linalg.norm(xy[env, end] - xy[env, t0], axis=-1)
    keep = cap_short_windows(displacement, cfg, rng)
    return env[keep].astype(np.int64), t0[keep].astype(np.int64)


# The record fields a window's history is computed from (`history_features`).
HISTORY_FIELDS = ("pos_world", "yaw", "energy", "proprio", "base_vel")


def history_features(records: Mapping[str, jnp.ndarray], cfg: WindowConfig) -> dict[str, jnp.ndarray]:
    """The history inputs of one window from its records: the one definition shared by the training
    windows (`cut_windows`) and the planner's online observation (`fdm_jax.plan.observe`).

    Args:
      records: the `HISTORY_FIELDS` of the last history_ticks + 1 ticks, oldest first, ending at t0:
        pos_world [S, 3] m and yaw [S] rad (world frame), energy [S], proprio [S, P],
        base_vel [S, 6] (S = 19 by default). Pure jnp: jit, vmap (over windows or envs) and scan apply.
      cfg: the history layout (history_len, history_stride).

    Returns:
      history_state [H, 5]: x, y, sin yaw, cos yaw in the heading frame at t0, energy (raw sum torque^2 *
        1e-3); history_proprio [H, P]; history_base_vel [H, 6] (linear, angular velocity, base frame); all
        float32, from the records at ticks t0 - stride * (H - 1 - k).

    The paper's state also holds a base-contact flag. Here an episode ends at its first base contact (the
    base box is the failure volume, not a collider), so no window's history can hold one: the flag would
    be a constant input, and it is left out.
    """
    span = cfg.history_ticks + 1
    for name in HISTORY_FIELDS:
        if jnp.shape(records[name])[0] != span:
            raise ValueError(f"records[{name!r}] holds {jnp.shape(records[name])[0]} ticks; a history needs "
                             f"the last history_ticks + 1 = {span}, oldest first")
    picked = {name: jnp.asarray(records[name])[::cfg.history_stride] for name in HISTORY_FIELDS}
    xy, yaw = picked["pos_world"][:, :2], picked["yaw"]
    history_state = jnp.concatenate([
        pose_in_frame(xy, yaw, xy[-1], yaw[-1]),
        picked["energy"][:, None].astype(jnp.float32),
    ], axis=-1).astype(jnp.float32)
    return {
        "history_state": history_state,
        "history_proprio": picked["proprio"].astype(jnp.float32),
        "history_base_vel": picked["base_vel"].astype(jnp.float32),
    }


def cut_windows(traj: dict[str, np.ndarray], env: np.ndarray, t0: np.ndarray,
                cfg: WindowConfig) -> dict[str, np.ndarray]:
    """The history and future arrays of the windows starting at (env [M], t0 [M]).

    Returns a dict of numpy arrays:
      history_state [M, H, 5], history_proprio [M, H, P], history_base_vel [M, H, 6]: see
        `history_features`.
      commands [M, F, 3]: the command held during each prediction step.
      future_pose [M, F, 4]: x, y, sin yaw, cos yaw at the end of each step, heading frame at t0, frozen
        at the first failure.
      future_failure [M, F] bool: failed by the end of each step.
      env_id [M], t0 [M] int32 (env index within `traj`); pose_world_t0 [M, 3]: x, y, yaw.
    """
    pos, yaw = traj["pos_world"], traj["yaw"]
    span = t0[:, None] - np.arange(cfg.history_ticks, -1, -1)[None, :]
    steps = t0[:, None] + cfg.future_stride * np.arange(1, cfg.future_len + 1)[None, :]
    fail_tick = episode_failure_tick(traj["failed"], episodes_of(traj))[env, t0][:, None]
    # Reading the episode's failure tick makes the labels frozen from the failure on by construction,
    # whatever the records hold afterwards (a frozen env, or the next episode after a respawn).
    future = np.minimum(steps, fail_tick)
    e = env[:, None]
    history = jax.vmap(functools.partial(history_features, cfg=cfg))(
        {name: traj[name][e, span] for name in HISTORY_FIELDS})
    future_pose = pose_in_frame(pos[e, future, :2], yaw[e, future], pos[env, t0, None, :2],
                                        yaw[env, t0, None])
    command_ticks = steps - cfg.future_stride
    return {
        **{name: np.asarray(value) for name, value in history.items()},
        "commands": traj["command"][e, command_ticks].astype(np.float32),
        "future_pose": np.asarray(future_pose, np.float32),
        "future_failure": steps >= fail_tick,
        "env_id": env.astype(np.int32),
        "t0": t0.astype(np.int32),
        "pose_world_t0": np.concatenate([pos[env, t0, :2], yaw[env, t0, None]], axis=-1).astype(np.float32),
    }


@dataclasses.dataclass(frozen=True)
class SensingConfig:
    """Sensors evaluated at each window's t0; batch: the most windows per compiled call."""

    height_scan: sensors.HeightScanConfig = sensors.HeightScanConfig()
    lidar: sensors.LidarConfig = sensors.LidarConfig()
    batch: int = 512


@functools.lru_cache(maxsize=None)
def _batched_sensors(scan_cfg: sensors.HeightScanConfig, lidar_cfg: sensors.LidarConfig):
    def one(grid, pos_world, yaw):
        return sensors.height_scan(grid, pos_world, yaw, scan_cfg), sensors.lidar(grid, pos_world, yaw, lidar_cfg)
    return jax.jit(jax.vmap(one, in_axes=(None, 0, 0)))


def sense_windows(grid: HeightGrid, pos_world: np.ndarray, yaw: np.ndarray,
                  cfg: SensingConfig = SensingConfig()) -> dict[str, np.ndarray]:
    """Exteroception at window starts: pos_world [M, 3] m, yaw [M] rad (world frame).

    Returns height_scan [M, 60, 46] and lidar [M, 360] float32 (see `fdm_jax.robots.sensors`).
    """
    fn = _batched_sensors(cfg.height_scan, cfg.lidar)
    n = len(yaw)
    scans = [np.zeros((0,) + cfg.height_scan.shape, np.float32)]
    rays = [np.zeros((0, cfg.lidar.n_rays), np.float32)]
    start = 0
    while start < n:
        # Each call is padded to a power of two (at most cfg.batch), the last one to the smallest that
        # holds what is left: few compilations, and at most half a call of wasted work.
        size = min(cfg.batch, 1 << max(0, n - start - 1).bit_length())
        stop = min(start + size, n)
        pad = size - (stop - start)
        p = np.pad(np.asarray(pos_world[start:stop], np.float32), ((0, pad), (0, 0)), mode="edge")
        y = np.pad(np.asarray(yaw[start:stop], np.float32), (0, pad), mode="edge")
        scan, ray = fn(grid, jnp.asarray(p), jnp.asarray(y))
        scans.append(np.asarray(scan[:stop - start]))
        rays.append(np.asarray(ray[:stop - start]))
        start = stop
    return {"height_scan": np.concatenate(scans, axis=0), "lidar": np.concatenate(rays, axis=0)}
