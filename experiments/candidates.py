"""Where the learned planner's decisions go wrong: the FDM's forecasts of the candidates it actually
weighed, beside what the simulator says those candidates do.

    python experiments/candidates.py --run RUN --world nav3d --episodes 32 --seed 0 --fitted-threshold \\
        --path-weight 1 --replan-ticks 25 --every 2 --candidates 32 --clones 4 --out DIR

Runs the navigate benchmark's fdm row (the same world, goals and planner settings as `navigate`) and keeps
every robot's true state at each planning event. At every `every`-th event of an episode still running,
the event is replayed (`ClosedLoop.replay`: its last MPPI iteration's candidates), and `candidates` of
them, drawn at random, plus the plan the robot executed are rolled out by the pushed-clone oracle
(`fdm_jax.plan.oracle`: `clones` clones each, pushed by `perturbation` m/s) from that true state. The
oracle's verdict is what a model at the predictability floor would say, so the model is scored on the
distribution it plans on, not on random-command test windows.

Per candidate (the random ones): the FDM's risk flag (the planner's rule, any step above its threshold)
against the oracle's (more than half its clones failed), their F1, the average precision of the FDM's
highest step probability, its calibration, the threshold on it with the best F1 (on a validation tile
set: the planner's risk threshold fitted on the distribution it plans on), and how far the FDM's terminal
position lies from the clones' mean on candidates no clone failed. Per event, the two decisions that end episodes badly:
- the executed plan fails under the oracle (the road to a failure), split by whether the FDM itself rates
  it risky (MPPI executes its best candidate even when it trusts none: `navigate --unsafe-plan`);
- the FDM flags every probed candidate risky while the oracle finds one safe (the road to a time-out).
And the pick among the probed candidates alone that the planner's rule would make (the one the FDM rates
safe and forecasts nearest the goal): how often the oracle says it fails and how much nearer the goal it
really ends, beside the progress of the oracle's own pick. Unlike the executed plan's, these follow the
model being scored, so they compare models on the same probes (`--probes`).
Everything is also given per tile kind (stairs and ramps binned by size). Writes OUT/candidates.json,
OUT/candidates.md and the probes themselves, OUT/probes.npz (with every event's observation).

Two uses of saved probes:
- `--probes DIR` forecasts the probes an earlier call wrote to DIR with another model (`--run`), without
  simulating: every model is scored on the same candidates and the same oracle verdicts, which tells
  models apart with far less noise than navigation episodes do (the states are those the earlier call's
  planner led its robots into).
- `--windows DIR` (with `--clones 1`) also writes every probed candidate as a training window: the
  event's observation, the candidate's commands and what the simulator did with them. Training on them
  labels the commands a planner weighs from the states it leads its robots into, which random-command and
  planner-driven collection never do (the executed commands of a replanning robot are no one candidate).
"""

from __future__ import annotations

import dataclasses
import functools
import io
import pathlib
import time
from typing import Literal

import jax
import jax.numpy as jnp
import numpy as np
import tyro

from fdm_jax import configure_runtime
from fdm_jax.data.collect import package_versions
from fdm_jax.data.storage import read_json, write_collection
from fdm_jax.data.windows import WindowConfig
from fdm_jax.eval.metrics import (calibration, f1_optimal_threshold, position_errors, precision_recall_curve,
                                  predicted_failing, window_failure_score)
from fdm_jax.geometry import pose_in_frame
from fdm_jax.io import write_bytes_atomic, write_json_atomic
from fdm_jax.plan import mppi, observe
from fdm_jax.plan.api import select_inputs
from fdm_jax.plan.closed_loop import ClosedLoop, history_at, planning_policy
from fdm_jax.plan.episodes import BenchmarkConfig, run_episodes
from fdm_jax.plan.navigate import NavigateArgs, benchmark_world, setup_benchmark, tile_label
from fdm_jax.plan.planners import planner_platform
from fdm_jax.plan.oracle import SimulatorOracle
from fdm_jax.sim.env import CONTROL_DT
from fdm_jax.sim.rollout import COMMAND_HOLD_TICKS
from fdm_jax.stats import failure_scores

ROW = "fdm"
ORACLE_RISK_THRESHOLD = 0.5  # the oracle planner's own: a candidate is risky where most clones fail
PROGRESS_MARGIN_M = 0.5  # a safe candidate this much closer to the goal than the executed plan is a better one


@dataclasses.dataclass(frozen=True)
class CandidateArgs:
    run: pathlib.Path
    """Training run of the fdm model."""
    out: pathlib.Path
    """Where candidates.json and candidates.md go."""
    world: str = "nav3d"
    episodes: int = 32
    batch_envs: int = 32
    seed: int = 0
    """The navigate tile set (as `navigate --seed`); also seeds the probed draws and the oracle's pushes."""
    path_weight: float = 0.0
    replan_ticks: int | None = None
    fitted_threshold: bool = False
    risk_threshold: float | None = None
    unsafe_plan: Literal["execute", "stop", "least_risky"] = "execute"
    risk_grade: float = 0.0
    """As `navigate`: the planner's settings."""
    every: int = 2
    """Probe every N-th planning event of each episode."""
    candidates: int = 32
    """Random candidates of the event's last iteration probed, beside the executed plan."""
    clones: int = 4
    perturbation: float = 1e-3
    """The oracle's pushed clones per candidate and their push, m/s (`navigate --oracle-*`)."""
    chunk: int = 8
    """Probed events the oracle simulates at once."""
    probes: pathlib.Path | None = None
    """An earlier call's --out: forecast its probes again with --run's model instead of probing anew (no
    simulation; world, seed, episodes and the probing settings, --clones among them, are that call's, from
    its candidates.json)."""
    thresholds: tuple[float, ...] = ()
    """Also score the planner's rule at each of these risk thresholds (candidates, blocked events, the
    pick), to choose a threshold on a validation tile set's probes."""
    windows: pathlib.Path | None = None
    """Also write every probed candidate as a training window to this collection directory (needs --clones
    1: a window is one simulated outcome)."""

    def __post_init__(self):
        for name in ("every", "candidates", "clones", "chunk"):
            if getattr(self, name) < 1:
                raise ValueError(f"--{name} must be a positive integer, got {getattr(self, name)}")
        if not self.perturbation > 0.0:
            raise ValueError(f"--perturbation must be > 0 m/s (exact clones all do the same), got {self.perturbation}")
        if not all(0.0 < t < 1.0 for t in self.thresholds):
            raise ValueError(f"--thresholds must be failure probabilities in (0, 1), got {self.thresholds}")
        if self.probes is not None and pathlib.Path(self.probes).resolve() == pathlib.Path(self.out).resolve():
            raise ValueError(f"--out {self.out} is --probes: write the new forecasts elsewhere, the probes stay")
        if self.windows is not None and self.probes is None and self.clones != 1:
            raise ValueError(f"--windows needs --clones 1 (a window is one simulated outcome; the probes of "
                             f"{self.clones} clones hold their mean), got --clones {self.clones}")

    def probing(self, earlier: dict) -> "CandidateArgs":
        """These args with the probing settings of the call whose args (candidates.json) are `earlier`."""
        args = dataclasses.replace(self, **{name: earlier[name] for name in PROBING_SETTINGS})
        if args.windows is not None and args.clones != 1:
            raise ValueError(f"--windows needs probes of one clone per candidate (a window is one simulated "
                             f"outcome); {self.probes} holds {args.clones} clones per candidate")
        return args


@dataclasses.dataclass(frozen=True)
class Probes:
    """P probed planning events, each with C + 1 candidates (index 0: the executed plan).

    label [P] tile kind; time_s [P]; goal [P, 2] robot frame m; executed_xy [P, 2] where the robot really
    was one command step (0.5 s) after the event, robot frame at the event (NaN where the loop replanned
    within the step or the records end sooner); commands [P, C+1, T, 3] the probed command sequences
    (vx, vy, yaw rate per 0.5 s step); fdm_pose, oracle_pose [P, C+1, T, 4] robot frame at the
    event (the oracle's: its clones' mean); fdm_failure [P, C+1, T] probabilities; oracle_failure
    [P, C+1, T] the share of clones failed by each step; episode [P] the event's episode; pose_world [P, 3]
    the robot's x, y, yaw at the event; observation: field -> [P, ...], the planner's observation at the
    event (`observe.observation_from_history`), so any model can forecast the same candidates again
    (`reforecast`); threshold: the planner's risk threshold."""

    label: np.ndarray
    time_s: np.ndarray
    goal: np.ndarray
    executed_xy: np.ndarray
    commands: np.ndarray
    fdm_pose: np.ndarray
    fdm_failure: np.ndarray
    oracle_pose: np.ndarray
    oracle_failure: np.ndarray
    episode: np.ndarray
    pose_world: np.ndarray
    observation: dict[str, np.ndarray]
    threshold: float

    def subset(self, mask: np.ndarray) -> "Probes":
        return jax.tree.map(lambda x: x[mask], self)


jax.tree_util.register_dataclass(Probes, data_fields=[f.name for f in dataclasses.fields(Probes)
                                                      if f.name != "threshold"], meta_fields=["threshold"])


def navigate_args(args: CandidateArgs) -> NavigateArgs:
    """The navigate call whose fdm row this probes."""
    return NavigateArgs(world=args.world, planner="fdm", out=args.out, run=args.run, episodes=args.episodes,
                        batch_envs=args.batch_envs, backend="mujoco", seed=args.seed,
                        replan_ticks=args.replan_ticks, path_weight=args.path_weight,
                        fitted_threshold=args.fitted_threshold, risk_threshold=args.risk_threshold,
                        unsafe_plan=args.unsafe_plan, risk_grade=args.risk_grade, progress=False)


class TruthRecorder:
    """`ClosedLoop(on_decide=...)`: the envs' true states (physics [N, nstate], env state [N]) per event."""

    def __init__(self):
        self.events: list[tuple[np.ndarray, object]] = []

    def __call__(self, phys, state) -> None:
        self.events.append((np.array(phys), state))

    def truth(self, pairs: list[tuple[int, int]]):
        """(physics [P, nstate], env state [P]) of (event, env) pairs, stacked."""
        phys = np.stack([self.events[e][0][i] for e, i in pairs])
        states = [jax.tree.map(lambda x, i=i: x[i], self.events[e][1]) for e, i in pairs]
        return phys, jax.tree.map(lambda *xs: jnp.stack(xs), *states)


def probe_candidates(args: CandidateArgs, cfg: BenchmarkConfig = BenchmarkConfig()) -> Probes:
    """Runs the fdm row and probes its planning events (module docstring)."""
    bench = setup_benchmark(navigate_args(args), cfg)
    model, mppi_cfg = bench.planner.model, bench.rows[ROW]
    if args.candidates > mppi_cfg.population:
        raise ValueError(f"--candidates {args.candidates}: the planner samples only {mppi_cfg.population} per "
                         "iteration; probe that many or fewer")
    recorder = TruthRecorder()
    loop = ClosedLoop(bench.sim, planning_policy(model, mppi_cfg), bench.replan_ticks, on_decide=recorder)
    oracle = SimulatorOracle(bench.sim, args.perturbation, args.seed, args.clones)
    rng = np.random.default_rng(args.seed)
    grid = bench.sim.terrain.grid

    observe_fn = jax.jit(lambda history: observe.observation_from_history(history, grid, loop.obs_cfg))
    forecast = jax.jit(functools.partial(forecast_one, model))
    parts = []
    for lo in range(0, args.episodes, args.batch_envs):
        hi = min(lo + args.batch_envs, args.episodes)
        recorder.events.clear()
        results, result = run_episodes(loop, model, mppi_cfg, bench.tiles.start_xy[lo:hi],
                                       bench.tiles.start_yaw[lo:hi], bench.goals[lo:hi], bench.keys[lo:hi], cfg)
        end_tick = np.round(results.path_time / CONTROL_DT).astype(int)
        pairs = [(e, i) for i in range(hi - lo) for e in range(0, len(recorder.events), args.every)
                 if e * loop.replan_ticks < end_tick[i]]
        commands, fdm_pose, fdm_failure, goals, executed, poses, observations = [], [], [], [], [], [], []
        for e, i in pairs:
            _, info = loop.replay(model.params, result, bench.keys[lo:hi], i, e)
            pick = rng.choice(len(info.commands), args.candidates, replace=False)
            probed = np.concatenate([info.plan[None], info.commands[pick]])
            history = history_at(result.records, i, e * loop.replan_ticks, loop.obs_cfg)
            observation = observe_fn(history)
            pose, failure = forecast(observation, jnp.asarray(probed))
            record = jax.tree.map(lambda x: x[-1], history)
            commands.append(probed)
            fdm_pose.append(np.asarray(pose))
            fdm_failure.append(np.asarray(failure))
            goals.append(np.asarray(observe.goal_in_robot_frame(jnp.asarray(bench.goals[lo + i]), record)))
            executed.append(executed_step(result.records, i, e * loop.replan_ticks, loop.replan_ticks, record))
            poses.append(np.append(np.asarray(record.pos_world[:2]), np.asarray(record.yaw)))
            observations.append(jax.tree.map(np.asarray, observation))
        commands = np.stack(commands)
        oracle_pose, oracle_failure = simulate_in_chunks(oracle, recorder, pairs, commands, args.chunk)
        labels = [tile_label(bench.tiles.kind[lo + i], bench.tiles.param[lo + i]) for _, i in pairs]
        times = np.array([e * loop.replan_ticks * CONTROL_DT for e, _ in pairs])
        parts.append(Probes(np.array(labels), times, np.stack(goals), np.stack(executed), commands,
                            np.stack(fdm_pose), np.stack(fdm_failure), oracle_pose, oracle_failure,
                            np.array([lo + i for _, i in pairs]), np.stack(poses).astype(np.float32),
                            jax.tree.map(lambda *xs: np.stack(xs), *observations),
                            mppi_cfg.rewards.risk_threshold))
    return jax.tree.map(lambda *xs: np.concatenate(xs), *parts)


def forecast_one(model, observation: dict, commands: jnp.ndarray):
    """One event's forecast (pose [K, T, 4], failure [K, T]) of commands [K, T, 3] from its observation."""
    return mppi.rollout(model, model.params, select_inputs(model, observation, ()), commands)


# Settings of the earlier call that --probes takes over: the probes are its, whatever this call's flags say.
PROBING_SETTINGS = ("world", "episodes", "batch_envs", "seed", "path_weight", "replan_ticks", "every",
                    "candidates", "clones", "perturbation")


def reforecast(args: CandidateArgs) -> tuple[CandidateArgs, Probes]:
    """(args with the probing settings of the call that wrote args.probes, its probes forecast by args.run's
    model under this call's threshold rule)."""
    args = args.probing(read_json(args.probes / "candidates.json")["args"])
    probes = read_probes(args.probes / "probes.npz")
    if not probes.observation:
        raise ValueError(f"{args.probes / 'probes.npz'} holds no observations (written by an older "
                         "candidates.py), so no other model can forecast its candidates; probe again")
    bench = setup_benchmark(navigate_args(args))
    model = bench.planner.model
    pose, failure = jax.jit(jax.vmap(functools.partial(forecast_one, model)))(
        probes.observation, jnp.asarray(probes.commands))
    return args, dataclasses.replace(probes, fdm_pose=np.asarray(pose), fdm_failure=np.asarray(failure),
                                     threshold=bench.rows[ROW].rewards.risk_threshold)


def candidate_windows(probes: Probes) -> dict[str, np.ndarray]:
    """Every probed candidate as a training window ([P * (C + 1), ...], the fields `collect` writes): the
    event's observation, the candidate's commands and the oracle's outcome of it (one clone: the pose it
    reached after each step, frozen at its failure as the env freezes, and whether it had failed)."""
    k = probes.commands.shape[1]

    def per_candidate(x):
        return np.repeat(x, k, axis=0)

    def flat(x):
        return x.reshape((-1,) + x.shape[2:])

    return {**{name: per_candidate(value) for name, value in probes.observation.items()},
            "commands": flat(probes.commands).astype(np.float32),
            "future_pose": flat(probes.oracle_pose).astype(np.float32),
            "future_failure": flat(probes.oracle_failure) > ORACLE_RISK_THRESHOLD,
            "env_id": per_candidate(probes.episode).astype(np.int32),
            "t0": per_candidate(np.round(probes.time_s / CONTROL_DT)).astype(np.int32),
            "pose_world_t0": per_candidate(probes.pose_world).astype(np.float32)}


def write_windows(args: CandidateArgs, probes: Probes) -> dict:
    """args.windows: the probed candidates as a collection (`candidate_windows`) of the benchmark's world."""
    world, _ = benchmark_world(args.world, args.seed, args.episodes)
    windows = candidate_windows(probes)
    metadata = {"source": "candidates", "platform": planner_platform("fdm", args.run), "world": args.world,
                "seed": args.seed, "planner_run": str(args.run), "episodes": args.episodes, "every": args.every,
                "candidates": args.candidates, "perturbation": args.perturbation, "dt": CONTROL_DT,
                "history_stride": WindowConfig().history_stride, "window_config": dataclasses.asdict(WindowConfig()),
                "proprio_dim": int(windows["history_proprio"].shape[-1]), "versions": package_versions()}
    return write_collection(args.windows, world, windows, metadata)


def executed_step(records: dict[str, np.ndarray], env: int, tick: int, replan_ticks: int, record) -> np.ndarray:
    """[2]: env's position COMMAND_HOLD_TICKS after `tick`, in the frame of `record` (its pose at `tick`);
    NaN where the loop replanned within that step or its records end sooner."""
    after = tick + COMMAND_HOLD_TICKS
    if replan_ticks != COMMAND_HOLD_TICKS or after >= records["pos_world"].shape[1]:
        return np.full(2, np.nan, np.float32)
    xy = jnp.asarray(records["pos_world"][env, after, :2])
    return np.asarray(pose_in_frame(xy, jnp.zeros(()), record.pos_world[:2], record.yaw)[:2])


def simulate_in_chunks(oracle: SimulatorOracle, recorder: TruthRecorder, pairs, commands: np.ndarray,
                       chunk: int) -> tuple[np.ndarray, np.ndarray]:
    """The oracle's (pose [P, K, T, 4], failure [P, K, T]) of commands [P, K, T, 3] from the pairs' true
    states, `chunk` events at a time (the last chunk padded, so the clones' tick compiles once)."""
    poses, failures = [], []
    for lo in range(0, len(pairs), chunk):
        part = pairs[lo:lo + chunk]
        padded = part + [part[-1]] * (chunk - len(part))
        oracle.set_truth(*recorder.truth(padded))
        batch = commands[lo:lo + chunk]
        batch = np.concatenate([batch, np.repeat(batch[-1:], chunk - len(part), axis=0)])
        pose, failure = oracle.simulate(batch)
        poses.append(pose[:len(part)])
        failures.append(failure[:len(part)])
    return np.concatenate(poses), np.concatenate(failures)


OBSERVATION_PREFIX = "observation."


def write_probes(path: pathlib.Path, probes: Probes) -> None:
    """The probes as .npz (one array per field, the observation's as observation.NAME), written atomically,
    to score again without simulating."""
    arrays = {f.name: getattr(probes, f.name) for f in dataclasses.fields(Probes) if f.name != "observation"}
    arrays.update({OBSERVATION_PREFIX + name: value for name, value in probes.observation.items()})
    buffer = io.BytesIO()
    np.savez_compressed(buffer, **arrays)
    write_bytes_atomic(path, buffer.getvalue())


def read_probes(path: pathlib.Path) -> Probes:
    with np.load(path) as arrays:
        missing = [f.name for f in dataclasses.fields(Probes) if f.name != "observation" and f.name not in arrays]
        if missing:
            raise ValueError(f"{path} lacks {missing}: it was written by an older candidates.py; probe again")
        fields = {f.name: arrays[f.name] for f in dataclasses.fields(Probes) if f.name != "observation"}
        fields["observation"] = {name[len(OBSERVATION_PREFIX):]: arrays[name] for name in arrays.files
                                 if name.startswith(OBSERVATION_PREFIX)}
        fields["threshold"] = float(fields["threshold"])
        return Probes(**fields)


def score(probes: Probes) -> dict:
    """Candidate- and decision-level scores of probed events (module docstring)."""
    # Both flagged by the planner's risk rule (`rewards.risk_cost`, all steps): some step above the threshold.
    fdm_risky = predicted_failing(probes.fdm_failure, probes.threshold)
    oracle_risky = predicted_failing(probes.oracle_failure, ORACLE_RISK_THRESHOLD)
    # Candidates: the random ones only (index 0, the executed plan, is what MPPI picked, not a sample).
    flags, truth = fdm_risky[:, 1:].ravel(), oracle_risky[:, 1:].ravel()
    fdm_score = window_failure_score(probes.fdm_failure[:, 1:].reshape(-1, probes.fdm_failure.shape[-1]))
    safe = (probes.oracle_failure[:, 1:, -1] == 0).ravel()
    gap = position_errors(probes.fdm_pose[:, 1:, -1], probes.oracle_pose[:, 1:, -1]).ravel()
    # Decisions: where the oracle's terminal goal distance of safe candidates beats the executed plan's.
    distance = np.linalg.norm(probes.oracle_pose[..., -1, :2] - probes.goal[:, None], axis=-1)
    best_safe = np.where(oracle_risky[:, 1:], np.inf, distance[:, 1:]).min(axis=1)
    plan_safe = ~oracle_risky[:, 0]
    # The executed plan the FDM itself rates risky: MPPI found no candidate it trusts and went on regardless.
    plan_risky = fdm_risky[:, 0]
    # What the planner's rule would pick from the probed candidates alone: the one the FDM rates safe that
    # it forecasts nearest the goal (the terminal goal term and the risk constraint of the reward).
    fdm_distance = np.linalg.norm(probes.fdm_pose[:, 1:, -1, :2] - probes.goal[:, None], axis=-1)
    accepted = ~fdm_risky[:, 1:]
    picks = accepted.any(axis=1)
    pick = np.where(accepted, fdm_distance, np.inf).argmin(axis=1)
    pick_risky = np.take_along_axis(oracle_risky[:, 1:], pick[:, None], axis=1)[:, 0]
    goal_distance = np.linalg.norm(probes.goal, axis=-1)
    pick_progress = goal_distance - np.take_along_axis(distance[:, 1:], pick[:, None], axis=1)[:, 0]
    oracle_picks = np.isfinite(best_safe)
    candidates = failure_scores(flags, truth)
    # The oracle's first step of the executed plan against what the robot did: how faithful the clones are.
    step_gap = np.linalg.norm(probes.oracle_pose[:, 0, 0, :2] - probes.executed_xy, axis=-1)
    step_gap = step_gap[np.isfinite(step_gap)]
    return {
        "events": len(probes.label),
        "candidates": int(flags.size),
        "oracle_risky_share": float(truth.mean()),
        "fdm_risky_share": float(flags.mean()),
        "f1": candidates["f1"], "precision": candidates["precision"], "recall": candidates["recall"],
        "false_alarm_rate": None if truth.all() else float(flags[~truth].mean()),
        "average_precision": precision_recall_curve(fdm_score, truth)["average_precision"],
        "calibration": calibration(fdm_score, truth),
        "f1_optimal_threshold": None if (best := f1_optimal_threshold(fdm_score, truth)) is None
        else {"threshold": best[0], "f1": best[1]},
        "terminal_gap_m": None if not safe.any() else {"mean": float(gap[safe].mean()),
                                                      "median": float(np.median(gap[safe]))},
        "oracle_step_gap_m": float(step_gap.mean()) if step_gap.size else None,
        "plan_fails": float((~plan_safe).mean()),
        "plan_rated_risky": float(plan_risky.mean()),
        "plan_fails_rated_risky": float((~plan_safe)[plan_risky].mean()) if plan_risky.any() else None,
        "plan_fails_rated_safe": float((~plan_safe)[~plan_risky].mean()) if (~plan_risky).any() else None,
        "blocked": float((fdm_risky[:, 1:].all(axis=1) & ~oracle_risky[:, 1:].all(axis=1)).mean()),
        "no_safe_candidate": float(oracle_risky[:, 1:].all(axis=1).mean()),
        "better_safe_candidate": float((plan_safe & (best_safe < distance[:, 0] - PROGRESS_MARGIN_M)).mean()),
        "pick_fails": float(pick_risky[picks].mean()) if picks.any() else None,
        "pick_progress_m": float(pick_progress[picks].mean()) if picks.any() else None,
        "oracle_pick_progress_m": float((goal_distance - best_safe)[oracle_picks].mean()) if oracle_picks.any() else None,
    }


def score_by_kind(probes: Probes) -> dict:
    """{"all": score, tile label: score}."""
    scores = {"all": score(probes)}
    for label in sorted(set(probes.label.tolist())):
        scores[label] = score(probes.subset(probes.label == label))
    return scores


def _pct(value) -> str:
    return "-" if value is None else f"{100 * value:.1f}"


def _m(value) -> str:
    return "-" if value is None else f"{value:.2f}"


def _step_gap(s: dict) -> str:
    gap = s.get("oracle_step_gap_m")
    return "" if gap is None else (f" The oracle's first step of the executed plan ends {gap:.3f} m from where "
                                   "the robot really was.")


def report(scores: dict, args: CandidateArgs, wall_s: float) -> str:
    """candidates.md: one row per tile kind."""
    lines = [f"# The FDM's candidates against the pushed-clone oracle ({args.world}, seed {args.seed})", "",
             f"`{args.episodes}` episodes of the fdm row of run `{args.run}`; every {args.every}. planning event "
             f"probed with {args.candidates} random candidates and the executed plan, {args.clones} clones each "
             f"pushed by {args.perturbation:g} m/s ({wall_s:.0f} s).{_step_gap(scores['all'])}", "",
             "| tiles | events | oracle risky (%) | FDM risky (%) | F1 | precision | recall | false alarms (%) | "
             "AP | terminal gap, safe (m) | plan fails (%) | plan rated risky (%) | plan fails, rated risky / "
             "safe (%) | blocked (%) | no safe candidate (%) | better safe candidate (%) | pick fails (%) | "
             "pick progress (m) | oracle's pick progress (m) |",
             "|---" * 19 + "|"]
    for label, s in scores.items():
        gap = "-" if s["terminal_gap_m"] is None else f"{s['terminal_gap_m']['mean']:.2f}"
        ap = "-" if s["average_precision"] is None else f"{s['average_precision']:.2f}"
        f1, precision, recall = ("-" if s[k] is None else f"{s[k]:.2f}" for k in ("f1", "precision", "recall"))
        lines.append(f"| {label} | {s['events']} | {_pct(s['oracle_risky_share'])} | {_pct(s['fdm_risky_share'])} | "
                     f"{f1} | {precision} | {recall} | {_pct(s['false_alarm_rate'])} | {ap} | {gap} | "
                     f"{_pct(s['plan_fails'])} | {_pct(s['plan_rated_risky'])} | "
                     f"{_pct(s['plan_fails_rated_risky'])} / {_pct(s['plan_fails_rated_safe'])} | "
                     f"{_pct(s['blocked'])} | {_pct(s['no_safe_candidate'])} | "
                     f"{_pct(s['better_safe_candidate'])} | {_pct(s['pick_fails'])} | {_m(s['pick_progress_m'])} | "
                     f"{_m(s['oracle_pick_progress_m'])} |")
    return "\n".join(lines) + "\n"


def sweep_report(sweep: dict) -> str:
    """The --thresholds table ("" without one)."""
    if not sweep:
        return ""
    lines = ["", "## The planner's rule at other risk thresholds", "",
             "| threshold | FDM risky (%) | F1 | blocked (%) | pick fails (%) | pick progress (m) |", "|---" * 6 + "|"]
    lines += [f"| {t} | {_pct(s['fdm_risky_share'])} | {_m(s['f1'])} | {_pct(s['blocked'])} | {_pct(s['pick_fails'])} | "
              f"{_m(s['pick_progress_m'])} |" for t, s in sweep.items()]
    return "\n".join(lines) + "\n"


def main(args: CandidateArgs, cfg: BenchmarkConfig = BenchmarkConfig()) -> dict:
    started = time.perf_counter()
    if args.windows is not None and pathlib.Path(args.windows).exists():
        raise ValueError(f"--windows {args.windows} exists; name a new directory (or remove it)")
    if args.probes is None:
        probes = probe_candidates(args, cfg)
    else:
        args, probes = reforecast(args)
    if args.windows is not None:
        write_windows(args, probes)
    scores = score_by_kind(probes)
    sweep = {f"{t:g}": score(dataclasses.replace(probes, threshold=t)) for t in args.thresholds}
    wall_s = time.perf_counter() - started
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    write_probes(out / "probes.npz", probes)
    result = {"args": {k: str(v) if isinstance(v, pathlib.Path) else v for k, v in dataclasses.asdict(args).items()},
              "wall_s": round(wall_s, 1), "scores": scores, "threshold_sweep": sweep}
    write_json_atomic(out / "candidates.json", result)
    markdown = report(scores, args, wall_s) + sweep_report(sweep)
    write_bytes_atomic(out / "candidates.md", markdown.encode())
    print(markdown)
    return result


if __name__ == "__main__":
    configure_runtime()
    main(tyro.cli(CandidateArgs))
