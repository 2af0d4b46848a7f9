"""The predictability floor: the error of a model that knew everything about the robot a sensor could know.

Robots are rolled out on a test world as the training data is (the training command sampler, respawns at
fresh spawn points) on the MuJoCo C backend. At each window start t0 the full state of every env is
cloned (its MuJoCo physics state and its env state: gait phase, last actions, failure state, as
`fdm_jax.plan.oracle` clones it) into two twins; one twin's base is pushed by a tiny horizontal velocity
along its heading, and both twins run the window's horizon (5 s) under the same commands. The twins start
from states no sensor tells apart, so no model can forecast the unperturbed twin better than the perturbed
one lands: their final distance is a lower bound of any model's final error on those windows, and the
share of windows whose failure labels differ bounds what a failure predictor can get right.

A window counts where the unperturbed twin's start is eligible for a training window
(`fdm_jax.data.windows.eligible_starts`: on a command boundary, its full history in its episode, not
failed, the horizon covered); the unperturbed twin's training-format window is kept so that any model is
scored on exactly those windows (`floor_metrics`).

Frames: world positions are m in the world frame; windows are in the heading frame at t0 (`cut_windows`).
"""

from __future__ import annotations

import dataclasses
import math
from typing import TYPE_CHECKING, Mapping, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from fdm_jax.data import windows as W
from fdm_jax.data.commands import RESPAWNS_PER_ENV_S, CommandConfig, command_schedule
from fdm_jax.eval.metrics import position_errors
from fdm_jax.robots import PLATFORM_NAMES
from fdm_jax.sim import env as env_lib
from fdm_jax.sim.backends import MujocoBackend
from fdm_jax.sim.env import CONTROL_DT
from fdm_jax.sim.rollout import COMMAND_HOLD_TICKS, Simulator, stack_records
from fdm_jax.stats import bootstrap_interval
from fdm_jax.terrain import build_world

if TYPE_CHECKING:  # the protocol only; report draws figures and is not needed to score
    from fdm_jax.eval.report import Model

# The training windows' layout: history, horizon (10 steps of one 0.5 s command hold), command boundaries.
WINDOWS = W.WindowConfig(dt=CONTROL_DT, future_stride=COMMAND_HOLD_TICKS)


@dataclasses.dataclass(frozen=True)
class FloorConfig:
    """starts_s: window start times, s from the rollout's start, on command boundaries (multiples of 0.5 s)
    and late enough for a full history; several starts per env sample more of its terrain. push_mps: the
    perturbation, m/s added to one twin's base velocity along its heading (0: exact twins). envs: robots
    per world. platform: one of `PLATFORM_NAMES`."""

    starts_s: tuple[float, ...] = (6.0, 11.0, 16.0)
    push_mps: float = 1e-3
    envs: int = 64
    platform: str = "quadruped"

    def __post_init__(self):
        object.__setattr__(self, "starts_s", tuple(float(s) for s in self.starts_s))
        boundary_s = COMMAND_HOLD_TICKS * CONTROL_DT
        earliest_s = WINDOWS.first_start * CONTROL_DT
        if not self.starts_s:
            raise ValueError("FloorConfig.starts_s is empty: give at least one window start, e.g. (6.0,)")
        for s in self.starts_s:
            ticks = s / CONTROL_DT
            if not (math.isfinite(s) and abs(ticks - round(ticks)) < 1e-6 and round(ticks) % COMMAND_HOLD_TICKS == 0
                    and s >= earliest_s):
                raise ValueError(f"FloorConfig.starts_s holds {s}: a window starts on a command boundary (a "
                                 f"multiple of {boundary_s:g} s) no earlier than {earliest_s:g} s (its history)")
        if any(b <= a for a, b in zip(self.starts_s, self.starts_s[1:])):
            raise ValueError(f"FloorConfig.starts_s = {self.starts_s} is not strictly increasing: sort the starts "
                             "and drop repeats")
        if not (math.isfinite(self.push_mps) and self.push_mps >= 0.0):
            raise ValueError(f"FloorConfig.push_mps = {self.push_mps}: the push is a speed >= 0 m/s, e.g. 1e-3")
        if isinstance(self.envs, bool) or not isinstance(self.envs, int) or self.envs < 1:
            raise ValueError(f"FloorConfig.envs = {self.envs!r}: give a whole number of robots >= 1, e.g. 64")
        if self.platform not in PLATFORM_NAMES:
            raise ValueError(f"FloorConfig.platform = {self.platform!r}: choose one of {', '.join(PLATFORM_NAMES)}")

    @property
    def start_ticks(self) -> tuple[int, ...]:
        """The window starts in control ticks."""
        return tuple(int(round(s / CONTROL_DT)) for s in self.starts_s)

    @property
    def rollout_ticks(self) -> int:
        """Ticks the commands must cover: up to the last window's end."""
        return self.start_ticks[-1] + WINDOWS.horizon_ticks


class RolloutInputs(NamedTuple):
    """What drives a world's rollout: spawns qpos [N, nq], qvel [N, nv]; commands [T, N, 3] per tick (the
    training sampler's 0.5 s holds); respawn pool [N, K, nq] (`Simulator.spawn_pool`)."""

    qpos: np.ndarray
    qvel: np.ndarray
    commands: np.ndarray
    pool: np.ndarray


class FloorWindows(NamedTuple):
    """M windows of one world. windows: the unperturbed twin's training-format windows, dict of [M, ...]
    arrays (`cut_windows` and `sense_windows`: history, commands, future_pose, future_failure, height_scan,
    lidar, env_id, t0, ...). twin_distance [M]: m between the twins' final (horizon) xy positions, world
    frame (a failed twin's frozen at its failure). failed, twin_failed [M] bool: the unperturbed / perturbed
    twin has failed or left the world by the horizon's end. env_id [M] int: the env each window comes from
    (its cluster for intervals)."""

    windows: dict[str, np.ndarray]
    twin_distance: np.ndarray
    failed: np.ndarray
    twin_failed: np.ndarray
    env_id: np.ndarray


def rollout_inputs(sim: Simulator, config: FloorConfig, seed: int) -> RolloutInputs:
    """Spawns, per-tick commands (`command_schedule` with `CommandConfig()`) and a respawn pool drawn from
    seed, as many restart poses per env as collection draws for a rollout of that length."""
    n_ticks = config.rollout_ticks
    qpos, qvel = sim.spawn(seed, config.envs)
    schedule = command_schedule(jax.random.key(seed), config.envs, n_ticks, CommandConfig())
    commands = np.repeat(schedule, COMMAND_HOLD_TICKS, axis=1)[:, :n_ticks].transpose(1, 0, 2)
    per_env = max(1, math.ceil(RESPAWNS_PER_ENV_S * n_ticks * CONTROL_DT))
    # Another seed than the spawns': the same one would draw the first restart poses on the spawn points.
    pool = sim.spawn_pool(seed + 1, config.envs, per_env)
    return RolloutInputs(qpos, qvel, commands.astype(np.float32), pool)


def _host(record: env_lib.TickRecord) -> env_lib.TickRecord:
    return jax.tree.map(np.asarray, record)


def roll_to_starts(sim: Simulator, inputs: RolloutInputs, start_ticks: tuple[int, ...]):
    """The rollout up to the last start, tick by tick as `Simulator.run` steps the MuJoCo C backend (host
    ticks, ended envs respawning at their next pool pose).

    Returns (records: [t_last + 1] list of host TickRecords [N], episodes: [t_last + 1] list of [N] int,
    clones: per start, (phys [N, nstate], EnvState [N], episode [N]) just after record t0, which is what
    `Simulator.run` would step on from).
    """
    phys, state = sim.initial(inputs.qpos, inputs.qvel)
    episode = jnp.zeros(len(inputs.qpos), jnp.int32)
    pool = jnp.asarray(inputs.pool, jnp.float32)
    records, episodes, clones = [_host(state.record)], [np.asarray(episode)], []
    for t in range(start_ticks[-1]):
        phys, state = sim.host_tick(phys, state, inputs.commands[t])
        records.append(_host(state.record))
        episodes.append(np.asarray(episode))
        if np.asarray(state.frozen).any():
            phys, state, episode = sim.respawn(sim.terrain, phys, state, episode, pool)
        if t + 1 in start_ticks:
            clones.append((phys, state, np.asarray(episode)))
    return records, episodes, clones


def roll_twins(sim: Simulator, clones: list, start_ticks: tuple[int, ...], commands: np.ndarray,
               push_mps: float) -> list:
    """Both twins of every env at every start, one batch of 2 S N envs for the horizon H.

    clones: per start, (phys [N, nstate], EnvState [N], episode) (`roll_to_starts`); commands [T, N, 3].
    Row (k S + s) N + i is env i at start s, twin k (0: the exact clone, 1: pushed by push_mps m/s along
    its heading, world frame). Twins do not respawn: an ended one stays frozen, and its labels with it.

    Returns [H] list of host TickRecords [2 S N], the records after ticks t0 + 1 .. t0 + H.
    """
    horizon = WINDOWS.horizon_ticks
    phys = np.concatenate([p for p, _, _ in clones])
    state = jax.tree.map(lambda *xs: jnp.concatenate(xs), *[s for _, s, _ in clones])
    yaw = np.asarray(state.record.yaw, np.float64)
    push = push_mps * np.stack([np.cos(yaw), np.sin(yaw), np.zeros_like(yaw)], axis=-1)
    phys = np.concatenate([phys, sim.backend.pushed(phys, push)])
    state = jax.tree.map(lambda x: jnp.concatenate([x, x]), state)
    held = np.concatenate([commands[t0:t0 + horizon] for t0 in start_ticks], axis=1)  # [H, S N, 3]
    held = np.concatenate([held, held], axis=1)
    records = []
    for tick in range(horizon):
        phys, state = sim.host_tick(phys, state, held[tick])
        records.append(_host(state.record))
    return records


def twin_trajectory(records: list, episodes: list, twin_records: list, twin_episode: np.ndarray, rows: slice,
                    t0: int, commands: np.ndarray) -> dict[str, np.ndarray]:
    """One twin's trajectory as `Simulator.run` returns it, [N, t0 + H + 1, ...]: the shared records up to
    t0, then the twin's (its `rows` of `twin_records`, in the episode `twin_episode` [N])."""
    own = [jax.tree.map(lambda x: x[rows], r) for r in twin_records]
    return stack_records(records[:t0 + 1] + own, commands[:t0 + len(own)],
                         episodes[:t0 + 1] + [twin_episode] * len(own))


def simulate_twin_windows(sim: Simulator, config: FloorConfig, seed: int) -> FloorWindows:
    """`twin_windows` on a given Simulator (MuJoCo C backend) of the world, reusing its compiled ticks."""
    if not isinstance(sim.backend, MujocoBackend):
        raise ValueError(f"the twins are cloned and stepped on the host: give a Simulator with the 'mujoco' "
                         f"backend, not {sim.backend.name!r}")
    inputs = rollout_inputs(sim, config, seed)
    starts = config.start_ticks
    records, episodes, clones = roll_to_starts(sim, inputs, starts)
    twin_records = roll_twins(sim, clones, starts, inputs.commands, config.push_mps)
    n, n_starts, end_offset = config.envs, len(starts), WINDOWS.horizon_ticks
    parts, sensed_at, distance, failed, twin_failed = [], [], [], [], []
    for s, t0 in enumerate(starts):
        a, b = (twin_trajectory(records, episodes, twin_records, clones[s][2],
                                slice((k * n_starts + s) * n, (k * n_starts + s + 1) * n), t0, inputs.commands)
                for k in (0, 1))
        env = np.flatnonzero(W.eligible_starts(a["failed"], a["valid"], W.episodes_of(a), WINDOWS)[:, t0])
        end = t0 + end_offset
        parts.append(W.cut_windows(a, env, np.full(len(env), t0), WINDOWS))
        sensed_at.append((a["pos_world"][env, t0], a["yaw"][env, t0]))
        distance.append(np.linalg.norm(a["pos_world"][env, end, :2] - b["pos_world"][env, end, :2], axis=-1))
        failed.append(env_lib.frozen(a["failed"][env, end], a["valid"][env, end]))
        twin_failed.append(env_lib.frozen(b["failed"][env, end], b["valid"][env, end]))
    windows = {name: np.concatenate([p[name] for p in parts]) for name in parts[0]}
    windows.update(W.sense_windows(sim.grid, np.concatenate([p for p, _ in sensed_at]),
                                   np.concatenate([y for _, y in sensed_at])))
    return FloorWindows(windows, np.concatenate(distance).astype(np.float64), np.concatenate(failed),
                        np.concatenate(twin_failed), windows["env_id"].astype(np.int64))


def twin_windows(config: FloorConfig, world_name: str, seed: int) -> FloorWindows:
    """The twin windows of the world `world_name` drawn from seed, its robots rolled out from seed
    (`simulate_twin_windows`); M windows, start-major (all envs at the first start, then the next)."""
    world = build_world(world_name, seed)
    return simulate_twin_windows(Simulator(config.platform, world, "mujoco"), config, seed)


def _mean(values: np.ndarray) -> float | None:
    return float(np.mean(values)) if len(values) else None


def _interval(n: int, statistic, groups: np.ndarray) -> list[float] | None:
    """95 % env-clustered bootstrap interval of statistic(indices) over n windows; None without windows."""
    return bootstrap_interval(n, statistic, groups=groups) if n else None


def model_floor_metrics(final_error: np.ndarray, distance: np.ndarray, groups: np.ndarray) -> dict:
    """One model against the floor on the same K windows: final_error, distance [K] m, groups [K] env ids.

    final_error_mean_m and its interval; ratio_to_floor = mean error / mean twin distance and its interval
    (the same resampled windows for both means; None where the floor is 0, e.g. exact twins).
    """
    def ratio(i):
        floor = distance[i].mean()
        return float(final_error[i].mean() / floor) if floor > 0 else None

    n = len(final_error)
    return {
        "final_error_mean_m": _mean(final_error),
        "final_error_mean_ci95": _interval(n, lambda i: float(final_error[i].mean()), groups),
        "ratio_to_floor": ratio(np.arange(n)) if n else None,
        "ratio_to_floor_ci95": _interval(n, ratio, groups),
    }


def floor_metrics(floor: FloorWindows, models: Mapping[str, Model]) -> dict:
    """The floor of one world and each model's final error on the same windows.

    floor: M windows (`twin_windows`). models: name -> anything with predict(windows) -> (future_pose
    [N, T, 4], failure_prob [N, T]) (`ConstantVelocityModel`, `load_model`).

    Returns a dict of plain numbers (None where undefined: no windows): windows (M), windows_neither_fails
    (K: neither twin fails, the windows positions are compared on), envs (distinct envs of the M);
    twin_distance_mean_m with its 95 % env-clustered bootstrap interval twin_distance_mean_ci95,
    twin_distance_median_m, twin_distance_q90_m, over the K; failure_disagreement (share of the M whose
    twins' failure labels differ) with failure_disagreement_ci95; models: name -> `model_floor_metrics`
    of its final (horizon) xy error on the K.
    """
    neither = ~floor.failed & ~floor.twin_failed
    distance, groups = floor.twin_distance[neither], floor.env_id[neither]
    disagree = (floor.failed != floor.twin_failed).astype(np.float64)
    n_all, n = len(disagree), int(neither.sum())
    subset = {name: value[neither] for name, value in floor.windows.items()}
    truth = subset["future_pose"]
    scored = {}
    for name, model in models.items():
        final = position_errors(model.predict(subset)[0], truth)[:, -1] if n else np.zeros(0)
        scored[name] = model_floor_metrics(final, distance, groups)
    return {
        "windows": n_all,
        "windows_neither_fails": n,
        "envs": int(len(np.unique(floor.env_id))),
        "twin_distance_mean_m": _mean(distance),
        "twin_distance_mean_ci95": _interval(n, lambda i: float(distance[i].mean()), groups),
        "twin_distance_median_m": float(np.median(distance)) if n else None,
        "twin_distance_q90_m": float(np.quantile(distance, 0.9)) if n else None,
        "failure_disagreement": _mean(disagree),
        "failure_disagreement_ci95": _interval(n_all, lambda i: float(disagree[i].mean()), floor.env_id),
        "models": scored,
    }
