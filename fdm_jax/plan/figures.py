"""Figures of navigation episodes: the executed path and the planner's candidates over the height map."""

from __future__ import annotations

import dataclasses
import pathlib

import numpy as np

from fdm_jax.geometry import rotate_2d
from fdm_jax.io import png_bytes, write_bytes_atomic
from fdm_jax.plan import mppi
from fdm_jax.plan.episodes import BenchmarkConfig, EpisodeResults
from fdm_jax.sim import env as env_lib
from fdm_jax.terrain.grid import World


# Candidates by predicted failure probability, green (safe) to red, in every figure and view.
RISK_CMAP = "RdYlGn_r"


@dataclasses.dataclass(frozen=True)
class PlanningEvent:
    """One replayed planning event of an episode: at control tick `tick`, the candidates' predicted paths
    [K, T+1, 2] world m (from the robot's position), rewards [K] and risk [K] (the highest predicted
    failure probability over the horizon)."""

    tick: int
    paths: np.ndarray
    rewards: np.ndarray
    risk: np.ndarray


def episode_figure(world: World, xy: np.ndarray, goal_xy: np.ndarray, events: list[PlanningEvent], title: str,
                   success_radius_m: float):
    """One episode over the height map: the executed path xy [T, 2], the goal [2], and per shown planning
    event its candidates coloured by risk, the highest-reward one drawn on top."""
    from matplotlib.collections import LineCollection
    from matplotlib.colors import Normalize
    from matplotlib.figure import Figure
    from matplotlib.patches import Circle

    points = np.concatenate([xy, goal_xy[None]] + [e.paths.reshape(-1, 2) for e in events])
    lo, hi = points.min(axis=0) - 0.5, points.max(axis=0) + 0.5
    res, origin = world.resolution, np.asarray(world.origin)
    c0, r0 = np.maximum(((lo - origin) / res).astype(int), 0)
    c1, r1 = np.minimum(((hi - origin) / res).astype(int) + 2, np.array(world.heights.shape)[::-1])
    fig = Figure(figsize=(7.0, 5.0), layout="constrained")
    ax = fig.subplots()
    image = ax.imshow(world.heights[r0:r1, c0:c1], origin="lower", cmap="gray_r", interpolation="nearest",
                      extent=(origin[0] + res * (c0 - 0.5), origin[0] + res * (c1 - 0.5),
                              origin[1] + res * (r0 - 0.5), origin[1] + res * (r1 - 0.5)))
    fig.colorbar(image, ax=ax, label="terrain height (m)", shrink=0.8)
    lines = None
    for i, event in enumerate(events):
        # Thin and faint, so the terrain stays readable under a few hundred candidates.
        lines = LineCollection(event.paths, array=event.risk, cmap=RISK_CMAP, norm=Normalize(0.0, 1.0),
                               linewidths=0.4, alpha=0.25)
        ax.add_collection(lines)
        ax.plot(*event.paths[np.argmax(event.rewards)].T, color="tab:blue", lw=1.8,
                label="best candidate at a planning event" if i == 0 else None)
    if lines is not None:
        fig.colorbar(lines, ax=ax, label="candidate's predicted failure probability (max over 5 s)", shrink=0.8)
    ax.plot(*xy.T, color="black", lw=2.0, label="executed path")
    ax.plot(*xy[0], marker="o", color="black", ls="none", label="start")
    ax.add_patch(Circle(tuple(goal_xy), success_radius_m, fill=False, color="tab:green", lw=2.0))
    ax.plot(*goal_xy, marker="*", ms=12, color="tab:green", ls="none", label="goal")
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_aspect("equal")
    ax.set_xlabel("x, world (m)")
    ax.set_ylabel("y, world (m)")
    ax.set_title(title, fontsize="medium")
    ax.legend(loc="upper left", fontsize="small")
    return fig


def candidate_paths_world(info: mppi.PlanInfo, record_xy: np.ndarray, record_yaw: float) -> np.ndarray:
    """The candidates' predicted paths [K, T+1, 2] in the world frame, from the robot's pose at the event."""
    xy = np.asarray(rotate_2d(np.asarray(info.pose)[..., :2], record_yaw)) + record_xy
    return np.concatenate([np.broadcast_to(record_xy, (len(xy), 1, 2)), xy], axis=1)


def planning_event(tick: int, info: mppi.PlanInfo, record_xy: np.ndarray, record_yaw: float) -> PlanningEvent:
    """The event of one robot's planning call (info: its `PlanInfo`) at its pose (xy [2] world m, yaw rad)."""
    return PlanningEvent(tick, candidate_paths_world(info, record_xy, record_yaw), np.asarray(info.rewards.reward),
                         np.asarray(info.failure_prob).max(axis=-1))


def plan_figure(world: World, xy, yaw: float, goal_xy, info: mppi.PlanInfo,
                success_radius_m: float = BenchmarkConfig.success_radius_m):
    """One planning call of a robot at xy [2] world m, heading yaw rad, towards goal_xy [2] world m: the
    last iteration's candidates (info: the call's `PlanInfo`, one robot) over the height map, by risk."""
    xy = np.asarray(xy, np.float64)
    return episode_figure(world, xy[None], np.asarray(goal_xy), [planning_event(0, info, xy, float(yaw))],
                          "one planning call", success_radius_m)


def plot_events(n_ticks: int, replan_ticks: int, count: int = 3) -> list[int]:
    """`count` planning events spread over an episode of n_ticks ticks."""
    n_events = max(1, -(-n_ticks // replan_ticks))
    return sorted({int(e) for e in np.linspace(0, n_events - 1, count + 1)[:-1]})


def episode_events(loop, params, loop_result, keys, env: int, end_tick: int, count: int = 3) -> list[PlanningEvent]:
    """`count` planning events of episode `env` before end_tick, replayed from the records."""
    records, events = loop_result.records, []
    for event in plot_events(end_tick, loop.replan_ticks, count):
        _, info = loop.replay(params, loop_result, keys, env, event)
        tick = event * loop.replan_ticks
        events.append(planning_event(tick, info, records["pos_world"][env, tick, :2],
                                     float(records["yaw"][env, tick])))
    return events


def plot_episode(out: pathlib.Path, world: World, world_name: str, row: str, loop, params, loop_result, keys,
                 env: int, goal: np.ndarray, kind: str, results: EpisodeResults, cfg: BenchmarkConfig,
                 candidates: bool = True) -> str:
    """Draws episode `env` of a finished batch and writes it as a PNG under `out`; returns the file name.

    candidates: also draw the candidates of a few planning events, replayed from the records (a planner
    that plans from the true simulator state, the oracle, cannot be replayed: its path only)."""
    xy = loop_result.records["pos_world"][env, :, :2]
    end = int(round(results.path_time[env] / env_lib.CONTROL_DT))
    events = episode_events(loop, params, loop_result, keys, env, end) if candidates else []
    outcome = "success" if results.success[env] else ("failure" if results.failed[env] else "time-out")
    fig = episode_figure(world, xy[:end + 1], goal, events,
                         f"{world_name} / {row}: episode {env} ({kind}), {outcome} after {results.path_time[env]:.1f} s",
                         cfg.success_radius_m)
    name = f"episode_{world_name}_{row}_{env}.png"
    write_bytes_atomic(pathlib.Path(out) / name, png_bytes(fig))
    return name
