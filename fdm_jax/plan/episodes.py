"""Navigation benchmark episodes (paper, Planning Performance): goals, outcomes and the paper's metrics.

One episode per tile of a planning world: the robot starts at the tile's origin with yaw 0, its goal lies
4 m ahead with the paper's jitter (+-0.4 m in x, +-0.1 m in y). The planner replans at 10 Hz (every 5
control ticks). An episode succeeds when the base comes within 0.5 m of the goal, fails on base contact
(the env's failure label) or on leaving the world, and times out after 20 s. The paper also asks for the
robot to be slow there: `BenchmarkConfig.arrival_speed_mps` adds that condition; by default an episode
ends at arrival, so the path time does not depend on how the robot brakes.
"""

from __future__ import annotations

import dataclasses
from typing import Callable

import jax
import numpy as np

from fdm_jax.stats import wilson_interval
from fdm_jax.plan import mppi
from fdm_jax.plan.closed_loop import ClosedLoop, LoopResult, initial_policy_state
from fdm_jax.plan.model import PlanningModel
from fdm_jax.sim import env as env_lib


NEAR_GOAL_M = 1.0  # a time-out closer than this to its goal stalled at the goal, not on the way


@dataclasses.dataclass(frozen=True)
class BenchmarkConfig:
    """The episodes (docs/reference.md, Planner (MPPI): Benchmark).

    goal_jitter_m: (x, y) half-widths of the uniform jitter of each goal, m. success_radius_m: arrival
    distance to the goal. arrival_speed_mps: if set, an arrival also needs the base's planar speed below
    this (the paper's "and slow"). timeout_s: episode length. replan_ticks: control ticks per planning event
    (10 Hz; the oracle planner replans at its own rate).
    """

    goal_jitter_m: tuple[float, float] = (0.4, 0.1)
    success_radius_m: float = 0.5
    arrival_speed_mps: float | None = None
    timeout_s: float = 20.0
    replan_ticks: int = 5

    @property
    def timeout_ticks(self) -> int:
        return int(round(self.timeout_s / env_lib.CONTROL_DT))


def jittered_goals(goal_xy: np.ndarray, rng: np.random.Generator, cfg: BenchmarkConfig) -> np.ndarray:
    """goal_xy [n, 2] world m plus the uniform jitter -> [n, 2]."""
    return goal_xy + rng.uniform(-1.0, 1.0, goal_xy.shape) * np.asarray(cfg.goal_jitter_m)


def arrived(pos_world: np.ndarray, base_vel: np.ndarray, goal_world: np.ndarray, cfg: BenchmarkConfig) -> np.ndarray:
    """[...] bool: the base is within success_radius_m of its goal (and, with arrival_speed_mps, slower).

    pos_world [..., 3] m, base_vel [..., 6] base frame (linear first), goal_world broadcastable to [..., 2].
    """
    near = np.linalg.norm(pos_world[..., :2] - goal_world, axis=-1) < cfg.success_radius_m
    if cfg.arrival_speed_mps is None:
        return near
    return near & (np.linalg.norm(base_vel[..., :2], axis=-1) < cfg.arrival_speed_mps)


def _first_true(mask: np.ndarray) -> np.ndarray:
    """[N, T] bool -> [N] index of the first true, T where none."""
    return np.where(mask.any(axis=1), np.argmax(mask, axis=1), mask.shape[1])


@dataclasses.dataclass(frozen=True)
class EpisodeResults:
    """Per episode [N]: success, failure (base contact or left the world), path length m and time s up to
    the episode's end (arrival, failure or time-out), and the distance to the goal there, m."""

    success: np.ndarray
    failed: np.ndarray
    path_length: np.ndarray
    path_time: np.ndarray
    final_distance: np.ndarray

    @staticmethod
    def concatenate(parts: list["EpisodeResults"]) -> "EpisodeResults":
        return EpisodeResults(*(np.concatenate([getattr(p, f.name) for p in parts])
                                for f in dataclasses.fields(EpisodeResults)))


def episode_results(records: dict[str, np.ndarray], goal_world: np.ndarray, cfg: BenchmarkConfig) -> EpisodeResults:
    """Outcomes of N episodes from their records ([N, T, ...]) and goals [N, 2] world m.

    An episode ends at its first arrival tick (success, `arrived`), its first failed or invalid tick
    (failure; on the same tick, failure wins) or at the time-out.
    """
    xy = records["pos_world"][..., :2]
    arrival = _first_true(arrived(records["pos_world"], records["base_vel"], goal_world[:, None], cfg))
    failed = _first_true(env_lib.frozen(records["failed"], records["valid"]))
    end = np.minimum(np.minimum(arrival, failed), min(cfg.timeout_ticks, xy.shape[1] - 1))
    steps = np.linalg.norm(np.diff(xy, axis=1), axis=-1)
    before_end = np.arange(steps.shape[1])[None, :] < end[:, None]
    final_xy = np.take_along_axis(xy, end[:, None, None], axis=1)[:, 0]
    return EpisodeResults(success=arrival < np.minimum(failed, cfg.timeout_ticks + 1), failed=failed <= end,
                          path_length=np.sum(steps * before_end, axis=1), path_time=end * env_lib.CONTROL_DT,
                          final_distance=np.linalg.norm(final_xy - goal_world, axis=-1))


def benchmark_metrics(results: EpisodeResults) -> dict:
    """Success rate (with its 95 % Wilson interval), failure and time-out rates, the share of time-outs that
    ended within NEAR_GOAL_M of the goal and their mean speed (m/s), and mean path length (m) / time (s)
    over successful and over all episodes (the paper's MPL and MPT); None where there is nothing to average."""
    def mean(values):
        return float(np.mean(values)) if len(values) else None

    ok = results.success
    timed_out = ~ok & ~results.failed
    return {
        "success_rate": mean(ok.astype(float)),
        "success_ci95": wilson_interval(int(ok.sum()), int(len(ok))),
        "failure_rate": mean(results.failed.astype(float)),
        "timeout_rate": mean(timed_out.astype(float)),
        # What a time-out looks like: stalled near the goal, or slow all the way.
        "timeout_near_goal_rate": mean((results.final_distance[timed_out] < NEAR_GOAL_M).astype(float)),
        "timeout_mean_speed": mean(results.path_length[timed_out] / np.maximum(results.path_time[timed_out], 1e-9)),
        "mpl_success": mean(results.path_length[ok]),
        "mpl_all": mean(results.path_length),
        "mpt_success": mean(results.path_time[ok]),
        "mpt_all": mean(results.path_time),
        "episodes": int(len(ok)),
    }


def run_episodes(loop: ClosedLoop, model: PlanningModel, mppi_cfg: mppi.MPPIConfig, start_xy: np.ndarray,
                 start_yaw: np.ndarray, goal_world: np.ndarray, keys: jax.Array, cfg: BenchmarkConfig,
                 progress: Callable[[int], None] | None = None) -> tuple[EpisodeResults, LoopResult]:
    """One batch of episodes (starts [N, 2], yaws [N], goals [N, 2] world m, keys [N]), ended early once
    every episode is over."""
    sim = loop.sim
    qpos, qvel = sim.standing(start_xy, start_yaw)

    def all_over(record) -> bool:
        over = arrived(np.asarray(record.pos_world), np.asarray(record.base_vel), goal_world, cfg)
        return bool(np.all(over | env_lib.frozen(record.failed, record.valid)))

    result = loop.run(qpos, qvel, model.params, initial_policy_state(mppi_cfg, goal_world), keys,
                      cfg.timeout_ticks, stop=all_over, progress=progress)
    return episode_results(result.records, goal_world, cfg), result
