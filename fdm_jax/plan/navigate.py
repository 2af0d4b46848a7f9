"""`python -m fdm_jax navigate`: the closed-loop navigation benchmark (paper, Planning Performance).

One planning episode per tile of a planning world (`build_nav_world`): the robot starts at the tile's
origin with yaw 0, its goal lies 4 m ahead with the paper's jitter (+-0.4 m in x, +-0.1 m in y). The
planner replans at 10 Hz (every 5 control ticks) inside the simulation loop, from the observation it would
have online (`fdm_jax.plan.observe`). An episode succeeds when the base comes within 0.5 m of the goal
(the paper also asks for the robot to be slow there; we end at arrival, so the path time does not depend
on how the robot brakes), fails on base contact (the env's failure label) or on leaving the world, and
times out after 20 s. Episodes run batched.

The closed loop (`ClosedLoop`) runs any per-robot policy `(params, grid, state, history, key) -> (state,
command, info)` every `replan_ticks` ticks. On the `mujoco` backend it steps on the host with the
Simulator's compiled tick halves; on `mjx` observe, plan and step of a chunk of planning events are one
jitted `lax.scan`. It also gives collection its planner-generated commands (`planner_commands_rollout`).

Outputs in --out: metrics.json ({"worlds": {W: {PLANNER: {success_rate, mpl_success, mpl_all,
mpt_success, mpt_all, episodes}}}, "runs": ...; results of earlier calls with other worlds or planners
are kept), report.md (the table), and PNGs of a few episodes: the executed path and, at a few planning
events, the sampled candidates coloured by reward over the height map.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import pathlib
import time
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np
import tqdm
from flax import struct

from fdm_jax.io import write_bytes_atomic, write_json_atomic
from fdm_jax.plan import mppi, observe
from fdm_jax.plan.api import PlanningModel, planning_model, select_inputs
from fdm_jax.plan.heuristic import heuristic_mppi_config, heuristic_model
from fdm_jax.robots import PLATFORM_NAMES
from fdm_jax.sim import env as env_lib
from fdm_jax.sim import rollout
from fdm_jax.sim.backends import BACKEND_NAMES, MjxBackend
from fdm_jax.terrain import WorldConfig, build_nav_world
from fdm_jax.terrain.grid import HeightGrid, World
from fdm_jax.terrain.worlds import NAV_KINDS

PLANNERS = ("fdm", "kim", "heuristic")
NO_RISK_SUFFIX = "_no_risk"
METRIC_KEYS = ("success_rate", "mpl_success", "mpl_all", "mpt_success", "mpt_all", "episodes")


# --- planning models of trained runs --------------------------------------------------------------------

def kim_mppi_config(base: mppi.MPPIConfig) -> mppi.MPPIConfig:
    """The paper's tuning for the Kim et al. baseline (appendix): half the population, a tenth of the risk
    weight, because its conservative collision predictions block narrow passages otherwise."""
    return dataclasses.replace(base, population=base.population // 2,
                               rewards=dataclasses.replace(base.rewards, risk_weight=base.rewards.risk_weight / 10))


def without_risk(cfg: mppi.MPPIConfig) -> mppi.MPPIConfig:
    """The risk-term ablation: lambda_risk = 0 (which also zeroes the neighbour term built on it)."""
    return dataclasses.replace(cfg, rewards=dataclasses.replace(cfg.rewards, risk_weight=0.0))


def load_planner(planner: str, run: pathlib.Path | None,
                 platform: str | None = None) -> tuple[PlanningModel, mppi.MPPIConfig, str]:
    """(planning model, MPPI config, platform) of a benchmark planner.

    heuristic: the constant-velocity traversability baseline on `platform` (default quadruped); fdm, kim:
    the model of the training run `run` on the platform it was trained for (`platform`, if given, must
    match it).
    """
    if planner == "heuristic":
        platform = platform or "quadruped"
        return heuristic_model(), heuristic_mppi_config(mppi.MPPIConfig.for_platform(platform)), platform
    from fdm_jax.train.checkpoint import load_model

    trained = load_model(run)
    if trained.family.name != planner:
        raise ValueError(f"--run {run} holds a {trained.family.name!r} model, not {planner!r}; "
                         f"pass --planner {trained.family.name} or a run of the {planner} model")
    if platform is not None and trained.platform != platform:
        raise ValueError(f"--run {run} was trained on platform {trained.platform!r}, not --platform {platform!r}")
    platform = trained.platform
    base = mppi.MPPIConfig.for_platform(platform)
    return planning_model(trained), (base if planner == "fdm" else kim_mppi_config(base)), platform


# --- the policy: MPPI on the online observation ---------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class GoalSampler:
    """Random goals for planner-generated data: distance_m from the robot, uniform bearing; a goal is
    redrawn once the robot is within reached_m of it."""

    distance_m: tuple[float, float] = (2.0, 6.0)
    reached_m: float = 0.5

    def draw(self, key: jax.Array, xy_world: jnp.ndarray) -> jnp.ndarray:
        """[2] goal, world m, around xy_world [2]."""
        distance_key, bearing_key = jax.random.split(key)
        distance = jax.random.uniform(distance_key, (), minval=self.distance_m[0], maxval=self.distance_m[1])
        bearing = jax.random.uniform(bearing_key, (), minval=-jnp.pi, maxval=jnp.pi)
        return xy_world + distance * jnp.stack([jnp.cos(bearing), jnp.sin(bearing)])


@struct.dataclass
class PolicyState:
    """One robot's policy state: the planner's warm start (mean [T, 3]) and its goal [2], world m."""

    planner: mppi.PlannerState
    goal_world: jnp.ndarray


def planning_policy(model: PlanningModel, cfg: mppi.MPPIConfig,
                    obs_cfg: observe.ObservationConfig = observe.ObservationConfig(),
                    goals: GoalSampler | None = None) -> Callable:
    """The per-robot policy `(params, grid, state, history, key) -> (state, command [3], PlanInfo)`.

    history: TickRecord [S, ...] (see `observe`); the goal stays fixed, or with `goals` is redrawn on arrival.
    """

    def policy(params, grid: HeightGrid, state: PolicyState, history: env_lib.TickRecord, key: jax.Array):
        newest = jax.tree.map(lambda x: x[-1], history)
        goal = state.goal_world
        if goals is not None:
            goal_key, key = jax.random.split(key)
            arrived = jnp.linalg.norm(newest.pos_world[:2] - goal) < goals.reached_m
            goal = jnp.where(arrived, goals.draw(goal_key, newest.pos_world[:2]), goal)
        # Traced here, so this checks the fields' shapes against the model's inputs at compile time.
        inputs = select_inputs(model, observe.observation_from_history(history, grid, obs_cfg), ())
        goal_robot = observe.goal_in_robot_frame(goal, newest)
        planner, command, info = mppi.plan_step(model, cfg, params, state.planner, inputs, goal_robot, key)
        return PolicyState(planner, goal), command, info

    return policy


def initial_policy_state(cfg: mppi.MPPIConfig, goal_world: np.ndarray) -> PolicyState:
    """Batched start state for goals [N, 2] world m: every planner standing still."""
    mean = mppi.initial_mean(cfg)
    n = len(goal_world)
    return PolicyState(mppi.PlannerState(jnp.broadcast_to(mean, (n,) + mean.shape)),
                       jnp.asarray(goal_world, jnp.float32))


# --- the closed loop ------------------------------------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class LoopResult:
    """records: dict of [N, T+1, ...] arrays as `Simulator.run` returns them (T: ticks run; the loop may
    stop early). decisions: the policy state each planning event started from, leaves [E, N, ...]."""

    records: dict[str, np.ndarray]
    decisions: Any


def event_keys(keys: jax.Array, event) -> jax.Array:
    """Per-robot keys [N] of planning event `event`: each robot's stream depends on its own key only, so an
    episode plans the same whichever batch it runs in."""
    return jax.vmap(jax.random.fold_in, in_axes=(0, None))(keys, event)


class ClosedLoop:
    """A per-robot policy (see `planning_policy`) in the loop with a Simulator's envs.

    run(...) replans every `replan_ticks` ticks from each env's history buffer and holds the command in
    between. chunk_events: planning events per compiled scan on the mjx backend.
    """

    def __init__(self, sim: rollout.Simulator, policy: Callable, replan_ticks: int,
                 obs_cfg: observe.ObservationConfig = observe.ObservationConfig(), chunk_events: int = 50):
        if replan_ticks < 1:
            raise ValueError(f"replan_ticks = {replan_ticks}: replan every 1 or more control ticks")
        self.sim, self.policy, self.replan_ticks, self.chunk_events = sim, policy, replan_ticks, chunk_events
        batched = jax.vmap(policy, in_axes=(None, None, 0, 0, 0))

        def decide(params, grid, state, history, keys, event):
            new_state, command, _ = batched(params, grid, state, history, event_keys(keys, event))
            return new_state, command

        self._decide = decide
        self._decide_jit = jax.jit(decide)
        self._init_history = jax.jit(jax.vmap(functools.partial(observe.init_history, cfg=obs_cfg)))
        self._push_jit = jax.jit(jax.vmap(observe.push_record))
        self._policy_jit = jax.jit(policy)
        self.obs_cfg = obs_cfg

    def replay(self, params, result: LoopResult, keys: jax.Array, env: int, event: int):
        """Re-runs planning event `event` of env `env` from a finished run: (command [3], PlanInfo).

        The command equals the one the loop executed (the observation is a pure function of the records);
        the PlanInfo holds the event's candidates, which the loop does not keep.
        """
        state = jax.tree.map(lambda x: jnp.asarray(x[event, env]), result.decisions)
        history = history_at(result.records, env, event * self.replan_ticks, self.obs_cfg)
        key = jax.random.fold_in(keys[env], event)
        _, command, info = self._policy_jit(params, self.sim.terrain.grid, state, history, key)
        return np.asarray(command), jax.tree.map(np.asarray, info)

    def run(self, qpos: np.ndarray, qvel: np.ndarray, params, policy_state, keys: jax.Array, n_ticks: int,
            stop: Callable[[env_lib.TickRecord], bool] | None = None,
            progress: Callable[[int], None] | None = None) -> LoopResult:
        """Runs N envs from (qpos [N, nq], qvel [N, nv]) for up to n_ticks ticks.

        params: the policy's parameters; policy_state: batched [N, ...]; keys: [N] one PRNG key per env.
        stop(record) -> bool, asked at every planning event with the batched current record: end early
        (when every episode is over). progress(ticks_done) is called as ticks complete.
        """
        sim = self.sim
        phys, state = sim.initial(qpos, qvel)
        history = self._init_history(state.record)
        run = self._run_mjx if isinstance(sim.backend, MjxBackend) else self._run_host
        records, commands, decisions = run(phys, state, history, params, policy_state, keys, n_ticks, stop,
                                           progress)
        decisions = jax.tree.map(lambda *xs: np.stack([np.asarray(x) for x in xs]), *decisions)
        return LoopResult(rollout.stack_records(records, np.concatenate(commands)), decisions)

    def _run_host(self, phys, state, history, params, policy_state, keys, n_ticks, stop, progress):
        records, commands, decisions = [state.record], [], []
        command = None
        for tick in range(n_ticks):
            if tick % self.replan_ticks == 0:
                if stop is not None and stop(jax.tree.map(np.asarray, state.record)):
                    break
                decisions.append(policy_state)
                policy_state, command = self._decide_jit(params, self.sim.terrain.grid, policy_state, history,
                                                         keys, tick // self.replan_ticks)
            phys, state = self.sim.host_tick(phys, state, command)
            history = self._push_jit(history, state.record)
            records.append(state.record)
            commands.append(np.asarray(command)[None])
            if progress:
                progress(tick + 1)
        return records, commands, decisions

    def _run_mjx(self, phys, state, history, params, policy_state, keys, n_ticks, stop, progress):
        records, commands, decisions = [jax.tree.map(np.asarray, state.record)], [], []
        n_events = -(-n_ticks // self.replan_ticks)
        carry = (phys, state, history, policy_state)
        for first in range(0, n_events, self.chunk_events):
            if stop is not None and stop(jax.tree.map(np.asarray, carry[1].record)):
                break
            events = jnp.arange(first, first + self.chunk_events)
            carry, (recs, chunk_commands, chunk_decisions) = self._scan_events(
                params, self.sim.terrain, carry, keys, events)
            # recs: [E, R, N, ...] -> ticks in order, clipped at n_ticks.
            ticks = min(n_ticks - first * self.replan_ticks, self.chunk_events * self.replan_ticks)
            recs = jax.tree.map(lambda x: np.asarray(x).reshape((-1,) + x.shape[2:])[:ticks], recs)
            records.extend(jax.tree.map(lambda x, i=i: x[i], recs) for i in range(ticks))
            commands.append(np.repeat(np.asarray(chunk_commands), self.replan_ticks, axis=0)[:ticks])
            n_decisions = -(-ticks // self.replan_ticks)
            decisions.extend(jax.tree.map(lambda x, i=i: x[i], chunk_decisions) for i in range(n_decisions))
            if progress:
                progress(first * self.replan_ticks + ticks)
        return records, commands, decisions

    @functools.cached_property
    def _scan_events(self):
        sim, replan = self.sim, self.replan_ticks
        push = jax.vmap(observe.push_record)

        def tick(terrain, command, carry, _):
            phys, state, history = carry
            phys, state = sim.tick(terrain, phys, state, command)
            return (phys, state, push(history, state.record)), state.record

        def scan_events(params, terrain, carry, keys, events):
            def event(carry, e):
                phys, state, history, policy_state = carry
                new_policy_state, command = self._decide(params, terrain.grid, policy_state, history, keys, e)
                (phys, state, history), recs = jax.lax.scan(
                    functools.partial(tick, terrain, command), (phys, state, history), None, length=replan)
                return (phys, state, history, new_policy_state), (recs, command, policy_state)
            return jax.lax.scan(event, carry, events)

        return jax.jit(scan_events)


def history_at(records: dict[str, np.ndarray], env: int, tick: int,
               obs_cfg: observe.ObservationConfig = observe.ObservationConfig()) -> env_lib.TickRecord:
    """The history buffer env `env` held at `tick`, rebuilt from the loop's records (ticks before the
    first repeat record 0, as the loop's buffer starts)."""
    ticks = np.clip(tick - np.arange(obs_cfg.buffer_ticks - 1, -1, -1), 0, None)
    fields = env_lib.TickRecord.__dataclass_fields__
    return env_lib.TickRecord(**{name: jnp.asarray(records[name][env, ticks]) for name in fields})


# --- planner-generated training data --------------------------------------------------------------------

@functools.lru_cache(maxsize=4)
def _data_loop(sim, model, cfg, goals, replan_ticks) -> ClosedLoop:
    """One loop (compiled once) per simulator, model and settings, shared by all collection batches."""
    return ClosedLoop(sim, planning_policy(model, cfg, goals=goals), replan_ticks)


def planner_commands_rollout(sim: rollout.Simulator, model: PlanningModel, cfg: mppi.MPPIConfig, key: jax.Array,
                             n_envs: int, seconds: float, goals: GoalSampler = GoalSampler(),
                             replan_ticks: int = rollout.COMMAND_HOLD_TICKS,
                             progress: Callable[[int], None] | None = None) -> dict[str, np.ndarray]:
    """Envs spawned on traversable cells, driven by the planner towards random goals (redrawn on arrival).

    Returns the records dict of `rollout.simulate` ([N, T, ...], T = seconds / 0.02 + 1), so collection
    windows it the same way. The default replans once per command hold (0.5 s), so every window's command
    step is exactly the command the robot executed.
    """
    n_ticks = int(round(seconds / env_lib.CONTROL_DT))
    spawn_key, goal_key, plan_key = jax.random.split(key, 3)
    qpos, qvel = sim.spawn(int(jax.random.randint(spawn_key, (), 0, 2**31 - 1)), n_envs)
    start_xy = jnp.asarray(qpos[:, :2], jnp.float32)
    goal_world = jax.vmap(goals.draw)(jax.random.split(goal_key, n_envs), start_xy)
    loop = _data_loop(sim, model, cfg, goals, replan_ticks)
    state = initial_policy_state(cfg, np.asarray(goal_world))
    return loop.run(qpos, qvel, model.params, state, jax.random.split(plan_key, n_envs), n_ticks,
                    progress=progress).records


# --- the benchmark ----------------------------------------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class BenchmarkConfig:
    """The episodes (REFERENCE.md, Planner (MPPI): Benchmark).

    goal_jitter_m: (x, y) half-widths of the uniform jitter of each goal, m. success_radius_m: arrival
    distance to the goal. timeout_s: episode length. replan_ticks: control ticks per planning event (10 Hz).
    """

    goal_jitter_m: tuple[float, float] = (0.4, 0.1)
    success_radius_m: float = 0.5
    timeout_s: float = 20.0
    replan_ticks: int = 5

    @property
    def timeout_ticks(self) -> int:
        return int(round(self.timeout_s / env_lib.CONTROL_DT))


def jittered_goals(goal_xy: np.ndarray, rng: np.random.Generator, cfg: BenchmarkConfig) -> np.ndarray:
    """goal_xy [n, 2] world m plus the uniform jitter -> [n, 2]."""
    return goal_xy + rng.uniform(-1.0, 1.0, goal_xy.shape) * np.asarray(cfg.goal_jitter_m)


def _first_true(mask: np.ndarray) -> np.ndarray:
    """[N, T] bool -> [N] index of the first true, T where none."""
    return np.where(mask.any(axis=1), np.argmax(mask, axis=1), mask.shape[1])


@dataclasses.dataclass(frozen=True)
class EpisodeResults:
    """Per episode [N]: success, failure (base contact or left the world), path length m and time s up to
    the episode's end (arrival, failure or time-out)."""

    success: np.ndarray
    failed: np.ndarray
    path_length: np.ndarray
    path_time: np.ndarray

    @staticmethod
    def concatenate(parts: list["EpisodeResults"]) -> "EpisodeResults":
        return EpisodeResults(*(np.concatenate([getattr(p, f.name) for p in parts])
                                for f in dataclasses.fields(EpisodeResults)))


def episode_results(records: dict[str, np.ndarray], goal_world: np.ndarray, cfg: BenchmarkConfig) -> EpisodeResults:
    """Outcomes of N episodes from their records ([N, T, ...]) and goals [N, 2] world m.

    An episode ends at its first tick within success_radius_m of the goal (success), its first failed or
    invalid tick (failure; on the same tick, failure wins) or at the time-out.
    """
    xy = records["pos_world"][..., :2]
    arrived = _first_true(np.linalg.norm(xy - goal_world[:, None], axis=-1) < cfg.success_radius_m)
    failed = _first_true(env_lib.frozen(records["failed"], records["valid"]))
    end = np.minimum(np.minimum(arrived, failed), min(cfg.timeout_ticks, xy.shape[1] - 1))
    steps = np.linalg.norm(np.diff(xy, axis=1), axis=-1)
    before_end = np.arange(steps.shape[1])[None, :] < end[:, None]
    return EpisodeResults(success=arrived < np.minimum(failed, cfg.timeout_ticks + 1), failed=failed <= end,
                          path_length=np.sum(steps * before_end, axis=1), path_time=end * env_lib.CONTROL_DT)


def benchmark_metrics(results: EpisodeResults) -> dict:
    """Success rate and mean path length (m) / time (s) over successful and over all episodes (the paper's
    MPL and MPT); None where there is no successful episode."""
    def mean(values):
        return float(np.mean(values)) if len(values) else None

    ok = results.success
    return {
        "success_rate": mean(ok.astype(float)),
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
        arrived = np.linalg.norm(record.pos_world[:, :2] - goal_world, axis=-1) < cfg.success_radius_m
        return bool(np.all(arrived | env_lib.frozen(record.failed, record.valid)))

    result = loop.run(qpos, qvel, model.params, initial_policy_state(mppi_cfg, goal_world), keys,
                      cfg.timeout_ticks, stop=all_over, progress=progress)
    return episode_results(result.records, goal_world, cfg), result


# --- figures ---------------------------------------------------------------------------------------------

def episode_figure(world: World, xy: np.ndarray, goal_xy: np.ndarray, events: list[tuple[np.ndarray, np.ndarray]],
                   title: str, success_radius_m: float):
    """One episode over the height map: the executed path xy [T, 2], the goal [2], and per shown planning
    event its candidates (paths [K, T+1, 2] world m, rewards [K]) coloured by reward."""
    from matplotlib.collections import LineCollection
    from matplotlib.colors import Normalize
    from matplotlib.figure import Figure
    from matplotlib.patches import Circle

    points = np.concatenate([xy, goal_xy[None]] + [paths.reshape(-1, 2) for paths, _ in events])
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
    for paths, rewards in events:
        # The risk penalty puts risky candidates far below the rest: clipping at the 10th percentile keeps
        # the spread of the safe ones visible.
        norm = Normalize(vmin=np.percentile(rewards, 10), vmax=rewards.max())
        lines = LineCollection(paths, array=rewards, cmap="viridis", norm=norm, linewidths=0.6, alpha=0.5)
        ax.add_collection(lines)
        ax.plot(*paths[np.argmax(rewards)].T, color="tab:red", lw=1.5)
    if lines is not None:
        fig.colorbar(lines, ax=ax, label="candidate reward (clipped below)", shrink=0.8)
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
    c, s = np.cos(record_yaw), np.sin(record_yaw)
    xy = np.asarray(info.pose)[..., :2] @ np.array([[c, s], [-s, c]]) + record_xy
    return np.concatenate([np.broadcast_to(record_xy, (len(xy), 1, 2)), xy], axis=1)


# --- the command ------------------------------------------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class NavigateArgs:
    """Closed-loop navigation benchmark: planner + simulated robot on a planning world."""

    world: str
    """Planning world: nav2d (pillars, box, cylinder, wall, cross) or nav3d (ramps, stairs)."""
    planner: str
    """fdm or kim (the model of --run), or heuristic (constant velocity on a traversability map)."""
    out: pathlib.Path
    """Output directory (metrics.json, report.md, PNGs); results for other worlds/planners there are kept."""
    run: pathlib.Path | None = None
    """Training run directory of the fdm or kim model."""
    episodes: int = 16
    """Episodes, one tile each (the world gets ceil(sqrt(episodes))^2 tiles)."""
    batch_envs: int = 16
    """Episodes simulated at once."""
    platform: str | None = None
    """Robot platform (default: the run's for fdm and kim, quadruped for heuristic)."""
    backend: str = "auto"
    """Physics backend; auto: mjx on an accelerator, mujoco on a CPU."""
    seed: int = 0
    """Seeds the world, the goal jitter and the planners' sampling."""
    risk_ablation: bool = False
    """Also run the planner with lambda_risk = 0 (row PLANNER_no_risk)."""
    plot_episodes: int = 3
    """Episodes drawn as PNGs (with candidates at a few planning events)."""
    progress: bool = True
    """Show a progress bar."""


def check_args(args: NavigateArgs) -> None:
    """Raises ValueError naming the first bad field and what to pass instead."""
    for name, valid in (("world", tuple(NAV_KINDS)), ("planner", PLANNERS), ("platform", PLATFORM_NAMES),
                        ("backend", BACKEND_NAMES)):
        if not (name == "platform" and args.platform is None) and getattr(args, name) not in valid:
            raise ValueError(f"unknown {name} {getattr(args, name)!r}; valid: {', '.join(valid)}")
    for name in ("episodes", "batch_envs"):
        value = getattr(args, name)
        if not isinstance(value, (int, np.integer)) or isinstance(value, bool) or value < 1:
            raise ValueError(f"--{name.replace('_', '-')} must be a positive integer, got {value!r}")
    if args.plot_episodes < 0:
        raise ValueError(f"--plot-episodes must be >= 0, got {args.plot_episodes}")
    if args.planner == "heuristic" and args.run is not None:
        raise ValueError("--planner heuristic uses no model; leave out --run")
    if args.planner != "heuristic" and args.run is None:
        raise ValueError(f"--planner {args.planner} needs --run RUN_DIR (a training run of the {args.planner} model)")


def read_metrics(path: pathlib.Path) -> dict:
    """metrics.json of earlier calls, or an empty one."""
    if not path.exists():
        return {"worlds": {}, "runs": {}}
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as err:
        raise ValueError(f"{path} is corrupt ({err}); delete it or pick another --out") from err


def _fmt(value, digits: int = 2) -> str:
    return "-" if value is None else f"{value:.{digits}f}"


def report_table(metrics: dict) -> str:
    """The paper's table (success %, MPL and MPT over successful and all episodes) as markdown."""
    lines = ["| world | planner | episodes | success (%) | MPL suc. (m) | MPL all (m) | MPT suc. (s) | MPT all (s) |",
             "|---|---|---|---|---|---|---|---|"]
    for world, planners in sorted(metrics["worlds"].items()):
        for planner, m in sorted(planners.items()):
            rate = None if m["success_rate"] is None else 100 * m["success_rate"]
            lines.append(f"| {world} | {planner} | {m['episodes']} | {_fmt(rate, 1)} | {_fmt(m['mpl_success'])} | "
                         f"{_fmt(m['mpl_all'])} | {_fmt(m['mpt_success'])} | {_fmt(m['mpt_all'])} |")
    return "\n".join(lines)


def plot_events(n_ticks: int, replan_ticks: int, count: int = 3) -> list[int]:
    """`count` planning events spread over an episode of n_ticks ticks."""
    n_events = max(1, -(-n_ticks // replan_ticks))
    return sorted({int(e) for e in np.linspace(0, n_events - 1, count + 1)[:-1]})


def navigate_main(args: NavigateArgs, cfg: BenchmarkConfig = BenchmarkConfig()) -> dict:
    """Runs the benchmark (module docstring); writes and returns metrics.json's content."""
    check_args(args)
    model, mppi_cfg, platform = load_planner(args.planner, args.run, args.platform)
    side = math.ceil(math.sqrt(args.episodes))
    world, tiles = build_nav_world(args.world, args.seed, WorldConfig(nav_tiles_per_side=side))
    n = args.episodes
    goals = jittered_goals(tiles.goal_xy[:n], np.random.default_rng(args.seed), cfg)
    sim = rollout.Simulator(platform, world, args.backend)
    base_key = jax.random.key(args.seed)
    keys = jax.vmap(lambda i: jax.random.fold_in(base_key, i))(jnp.arange(n))
    rows = {args.planner: mppi_cfg}
    if args.risk_ablation:
        rows[args.planner + NO_RISK_SUFFIX] = without_risk(mppi_cfg)
    out = pathlib.Path(args.out)
    metrics = read_metrics(out / "metrics.json")
    figures = []
    for row, row_cfg in rows.items():
        loop = ClosedLoop(sim, planning_policy(model, row_cfg), cfg.replan_ticks)
        started = time.perf_counter()
        parts, first = [], None
        with tqdm.tqdm(total=n * cfg.timeout_s, unit="sim-s", desc=f"navigate {args.world}/{row}",
                       disable=not args.progress, bar_format="{l_bar}{bar}| {n:.0f}/{total:.0f} sim-s") as bar:
            for lo in range(0, n, args.batch_envs):
                hi = min(lo + args.batch_envs, n)
                results, loop_result = run_episodes(loop, model, row_cfg, tiles.start_xy[lo:hi],
                                                    tiles.start_yaw[lo:hi], goals[lo:hi], keys[lo:hi], cfg)
                bar.update((hi - lo) * cfg.timeout_s)
                parts.append(results)
                first = loop_result if first is None else first
        wall_s = time.perf_counter() - started
        results = EpisodeResults.concatenate(parts)
        metrics["worlds"].setdefault(args.world, {})[row] = benchmark_metrics(results)
        metrics["runs"].setdefault(args.world, {})[row] = {
            "platform": platform, "backend": sim.backend.name, "seed": args.seed, "wall_s": round(wall_s, 2),
            "run": None if args.run is None else str(args.run), "kinds": list(tiles.kind[:n]),
            "success": results.success.tolist(), "failed": results.failed.tolist()}
        for env in range(min(args.plot_episodes, len(first.records["pos_world"]))):
            figures.append(_plot_episode(out, world, args.world, row, loop, model.params, first, keys, env,
                                         goals[env], tiles.kind[env], results, cfg))
    out.mkdir(parents=True, exist_ok=True)
    write_json_atomic(out / "metrics.json", metrics)
    report = ["# Navigation benchmark", "", report_table(metrics), ""] + [f"![{name}]({name})" for name in figures]
    write_bytes_atomic(out / "report.md", ("\n".join(report) + "\n").encode())
    print(report_table(metrics))
    print(f"wrote {out / 'metrics.json'}, {out / 'report.md'} and {len(figures)} plots")
    return metrics


def _plot_episode(out, world, world_name, row, loop, params, loop_result, keys, env, goal, kind, results, cfg):
    from fdm_jax.eval.plots import png_bytes

    records = loop_result.records
    xy = records["pos_world"][env, :, :2]
    end = int(round(results.path_time[env] / env_lib.CONTROL_DT))
    events = []
    for event in plot_events(end, cfg.replan_ticks):
        _, info = loop.replay(params, loop_result, keys, env, event)
        tick = event * cfg.replan_ticks
        paths = candidate_paths_world(info, xy[tick], float(records["yaw"][env, tick]))
        events.append((paths, np.asarray(info.rewards.reward)))
    outcome = "success" if results.success[env] else ("failure" if results.failed[env] else "time-out")
    fig = episode_figure(world, xy[:end + 1], goal, events,
                         f"{world_name} / {row}: episode {env} ({kind}), {outcome} after {results.path_time[env]:.1f} s",
                         cfg.success_radius_m)
    name = f"episode_{world_name}_{row}_{env}.png"
    write_bytes_atomic(pathlib.Path(out) / name, png_bytes(fig))
    return name
