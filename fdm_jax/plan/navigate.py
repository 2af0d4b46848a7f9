"""`python -m fdm_jax navigate`: the closed-loop navigation benchmark (paper, Planning Performance).

Episodes (`fdm_jax.plan.episodes`) of a planner (`fdm_jax.plan.planners`) in the loop with simulated
robots (`fdm_jax.plan.closed_loop`), batched. Outputs in --out: metrics.json ({"worlds": {W: {ROW:
{success_rate, success_ci95, failure_rate, timeout_rate, timeout_near_goal_rate, timeout_mean_speed,
mpl_success, mpl_all, mpt_success, mpt_all, episodes}}}, "runs": {W: {ROW: per-episode tile kinds, sizes
and outcomes, settings}}; results of earlier calls with other worlds or planners are kept), report.md (the
table, with success on the tiles the oracle solved where an oracle row exists, and successes by tile
kind), and PNGs of a few episodes
(`fdm_jax.plan.figures`): the executed path and, at a few planning events, the sampled candidates
coloured by their predicted failure probability over the height map.
"""

from __future__ import annotations

import dataclasses
import fcntl
import json
import math
import pathlib
import time
from typing import Literal

import jax
import jax.numpy as jnp
import numpy as np
import tqdm

from fdm_jax import paper
from fdm_jax.io import OutDir, write_bytes_atomic, write_json_atomic
from fdm_jax.models.runs import THRESHOLD_FILE, read_failure_threshold
from fdm_jax.plan.closed_loop import ClosedLoop, planning_policy
from fdm_jax.plan.episodes import BenchmarkConfig, EpisodeResults, benchmark_metrics, jittered_goals, run_episodes
from fdm_jax.plan.figures import plot_episode
from fdm_jax.plan.planners import (LEARNED, PLANNERS, BenchmarkPlanner, load_planner, planner_platform,
                                   planning_config, without_risk)
from fdm_jax.robots import PLATFORM_NAMES, Platform
from fdm_jax.sim import rollout
from fdm_jax.sim.backends import BACKEND_NAMES
from fdm_jax.terrain import WorldConfig, build_nav_world
from fdm_jax.terrain.grid import World
from fdm_jax.terrain.worlds import NAV_KINDS, NavTiles

NO_RISK_SUFFIX = "_no_risk"
METRIC_KEYS = ("success_rate", "success_ci95", "failure_rate", "timeout_rate", "timeout_near_goal_rate",
               "timeout_mean_speed", "mpl_success", "mpl_all", "mpt_success", "mpt_all", "episodes")


@dataclasses.dataclass(frozen=True)
class NavigateArgs:
    """Closed-loop navigation benchmark: planner + simulated robot on a planning world."""

    world: Literal[tuple(NAV_KINDS)]
    """Planning world: nav2d (pillars, box, cylinder, wall, cross) or nav3d (ramps, stairs)."""
    planner: Literal[PLANNERS]
    """fdm or kim (the model of --run), heuristic (constant velocity on a traversability map) or oracle (the
    simulator itself as the model: the benchmark's upper bound; mujoco backend)."""
    out: OutDir
    """Output directory (metrics.json, report.md, PNGs); results for other worlds/planners there are kept."""
    run: pathlib.Path | None = None
    """Training run directory of the fdm or kim model."""
    episodes: int = 16
    """Episodes, one tile each, at least 1 (the world gets ceil(sqrt(episodes))^2 tiles)."""
    batch_envs: int = 16
    """Episodes simulated at once, at least 1."""
    platform: Literal[PLATFORM_NAMES] | None = None
    """Robot platform (default: the run's for fdm and kim, quadruped for heuristic and oracle)."""
    backend: Literal[BACKEND_NAMES] = "auto"
    """Physics backend; auto: mjx on an accelerator, mujoco on a CPU."""
    seed: int = 0
    """Seeds the world, the goal jitter and the planners' sampling."""
    sampling_seed: int | None = None
    """Seeds only the planners' sampling (and the oracle's pushes), default --seed: the same tiles and goals
    with another draw, which measures how much a row's success owes to the planner's chance."""
    risk_ablation: bool = False
    """Also run the planner with lambda_risk = 0 (row PLANNER_no_risk)."""
    replan_ticks: int | None = None
    """Control ticks (20 ms) between planning events, at least 1; default 5 (10 Hz), the oracle 25 (2 Hz)."""
    row: str | None = None
    """Name of the planner's row in metrics.json (default: the planner's name)."""
    execute: Literal["best", "mean"] | None = None
    """Execute the best candidate seen (the paper, the default) or the final MPPI mean."""
    unsafe_plan: Literal["execute", "stop", "least_risky"] | None = None
    """Where the plan to execute is one the model rates risky: execute it (the paper, the default), stop,
    or execute the least risky candidate (`MPPIConfig.unsafe_plan`)."""
    path_weight: float = 0.0
    """Cost per metre of the mean distance to the goal over all steps, beside the terminal term (0: the
    paper's terminal-only goal term)."""
    risk_threshold: float | None = None
    """A candidate is risky if any step's failure probability exceeds this, in [0, 1) (default: the
    planner's, 0.5)."""
    risk_steps: int | None = None
    """Only the first N >= 1 prediction steps (0.5 s each) count towards the risk term (default: all, the
    paper's; `RewardConfig.risk_steps`)."""
    risk_grade: float = 0.0
    """Cost (>= 0) per unit of a risky candidate's highest step failure probability, beside lambda_risk, so that
    risky candidates rank by how risky they are (0: the paper's flat cost; `RewardConfig.risk_grade`)."""
    fitted_threshold: bool = False
    """fdm, kim: take the risk threshold from the run's failure threshold fitted on its validation set
    (`python -m fdm_jax threshold`) instead of 0.5."""
    oracle_perturbation: float = 0.0
    """Oracle only: push each of its clones by a random horizontal velocity of this size (>= 0 m/s, normal per
    axis), so that it knows the robot as a model at the predictability floor could (0: exact clones)."""
    oracle_clones: int = 1
    """Oracle only, with --oracle-perturbation: pushed clones per candidate, at least 1; a candidate's failure
    probability is the share of its clones that fail (`fdm_jax.plan.oracle`)."""
    population: int | None = None
    """MPPI candidates per iteration, more than the reward's risk neighbours: at least 4, the heuristic 5
    (default: the planner's; the oracle's 32)."""
    iterations: int | None = None
    """MPPI refinements per planning call, at least 1 (default: the planner's, 2)."""
    arrival_speed: float | None = None
    """If set, success also needs the base slower than this (> 0 m/s) within the goal radius (the paper's "and
    slow"); default: arrival alone."""
    plot_episodes: int = 3
    """Episodes drawn as PNGs, >= 0 (with candidates at a few planning events)."""
    progress: bool = True
    """Show a progress bar."""


def check_args(args: NavigateArgs) -> None:
    """Raises ValueError naming the first bad field and what to pass instead."""
    for name, valid in (("world", tuple(NAV_KINDS)), ("planner", PLANNERS), ("platform", PLATFORM_NAMES),
                        ("backend", BACKEND_NAMES)):
        if not (name == "platform" and args.platform is None) and getattr(args, name) not in valid:
            raise ValueError(f"unknown {name} {getattr(args, name)!r}; valid: {', '.join(valid)}")
    for name in ("episodes", "batch_envs", "replan_ticks", "risk_steps", "population", "iterations",
                 "oracle_clones"):
        value = getattr(args, name)
        if name in ("replan_ticks", "risk_steps", "population", "iterations") and value is None:
            continue
        if not isinstance(value, (int, np.integer)) or isinstance(value, bool) or value < 1:
            raise ValueError(f"--{name.replace('_', '-')} must be a positive integer, got {value!r}")
    if args.risk_threshold is not None and not 0.0 <= args.risk_threshold < 1.0:
        raise ValueError(f"--risk-threshold must be a probability in [0, 1), got {args.risk_threshold}")
    if not args.risk_grade >= 0.0:
        raise ValueError(f"--risk-grade must be a cost >= 0, got {args.risk_grade}")
    if args.fitted_threshold and (args.planner not in LEARNED or args.risk_threshold is not None):
        raise ValueError("--fitted-threshold takes the threshold of a trained run (--planner fdm or kim); "
                         "leave out --risk-threshold with it")
    if args.oracle_perturbation and args.planner != "oracle":
        raise ValueError(f"--oracle-perturbation is for --planner oracle, not {args.planner}; leave it out")
    if not args.oracle_perturbation >= 0.0:
        raise ValueError(f"--oracle-perturbation must be a speed >= 0 m/s, got {args.oracle_perturbation}")
    if args.oracle_clones > 1 and args.planner != "oracle":
        raise ValueError(f"--oracle-clones is for --planner oracle, not {args.planner}; leave it out")
    if args.arrival_speed is not None and not args.arrival_speed > 0.0:
        raise ValueError(f"--arrival-speed must be a positive speed in m/s, got {args.arrival_speed}")
    if args.plot_episodes < 0:
        raise ValueError(f"--plot-episodes must be >= 0, got {args.plot_episodes}")
    if args.planner not in LEARNED and args.run is not None:
        raise ValueError(f"--planner {args.planner} uses no trained model; leave out --run")
    if args.planner in LEARNED and args.run is None:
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


# Stairs (step height, m) and ramps (slope, deg) are reported in three bins of their size.
SIZE_BINS = {"stairs": ((0.2, 0.3), "m"), "ramp": ((25.0, 35.0), "deg")}


def tile_label(kind: str, param: float) -> str:
    """A tile's row in the by-kind table: its obstacle; stairs and ramps binned by step height / slope."""
    if kind not in SIZE_BINS:
        return kind
    (low, high), unit = SIZE_BINS[kind]
    size = "< %g" % low if param < low else ("< %g" % high if param < high else ">= %g" % high)
    return f"{kind} {size} {unit}"


def solvable_tiles(runs: dict) -> list[bool] | None:
    """Per episode of a world: whether the oracle planner reached the goal (one try each), or None without
    an oracle row. The oracle simulates every candidate with the real gait and physics, so a tile it does
    not solve is taken as beyond the platform (a single try: an unlucky sample can misjudge a hard tile)."""
    oracle = runs.get("oracle")
    return None if oracle is None else list(oracle["success"])


def _solvable_success(runs: dict, row: str) -> str:
    """'k/n' successes of a row on the tiles the oracle solved ('-' without an oracle row)."""
    solvable, episodes = solvable_tiles(runs), runs.get(row)
    if solvable is None or episodes is None or len(episodes["success"]) != len(solvable):
        return "-"
    hits = [ok for ok, can in zip(episodes["success"], solvable) if can]
    return f"{sum(hits)}/{len(hits)}"


def report_table(metrics: dict) -> str:
    """The paper's table (success %, MPL and MPT over successful and all episodes) with failure and time-out
    rates and success on the tiles the oracle solved, as markdown."""
    lines = ["| world | planner | episodes | success (%) [95 % Wilson] | paper (%) | on solvable tiles | "
             "failed (%) | timed out (%) | of those near the goal (%) | their speed (m/s) | MPL suc. (m) | "
             "MPL all (m) | MPT suc. (s) | MPT all (s) |", "|---" * 14 + "|"]
    for world, planners in sorted(metrics["worlds"].items()):
        runs = metrics.get("runs", {}).get(world, {})
        for planner, m in sorted(planners.items()):
            rate = None if m["success_rate"] is None else 100 * m["success_rate"]
            ci = m.get("success_ci95")
            interval = "" if not ci else f" [{100 * ci[0]:.1f}, {100 * ci[1]:.1f}]"
            failed, timed_out, near = (None if m.get(k) is None else 100 * m[k]
                                       for k in ("failure_rate", "timeout_rate", "timeout_near_goal_rate"))
            lines.append(f"| {world} | {planner} | {m['episodes']} | {_fmt(rate, 1)}{interval} | "
                         f"{paper.success(world, planner)} | {_solvable_success(runs, planner)} | "
                         f"{_fmt(failed, 1)} | {_fmt(timed_out, 1)} | {_fmt(near, 0)} | "
                         f"{_fmt(m.get('timeout_mean_speed'))} | {_fmt(m['mpl_success'])} | "
                         f"{_fmt(m['mpl_all'])} | {_fmt(m['mpt_success'])} | {_fmt(m['mpt_all'])} |")
    return "\n".join(lines)


def row_summary(world: str, row: str, m: dict, wall_s: float) -> str:
    """One log line of a benchmark row: success with its interval, failures and time-outs."""
    ci = m["success_ci95"]
    return (f"navigate {world}/{row}: success {100 * m['success_rate']:.1f} % [{100 * ci[0]:.1f}, {100 * ci[1]:.1f}], "
            f"failed {100 * m['failure_rate']:.1f} %, timed out {100 * m['timeout_rate']:.1f} % "
            f"({m['episodes']} episodes, {wall_s:.0f} s)")


def kind_table(metrics: dict) -> str:
    """Successes per tile kind (stairs and ramps by size) and planner, 'k/n', per world, as markdown."""
    tables = []
    for world, runs in sorted(metrics.get("runs", {}).items()):
        rows = sorted(r for r, run in runs.items() if "params" in run)
        if not rows:
            continue
        counts: dict[str, dict[str, list[int]]] = {}
        for row in rows:
            run = runs[row]
            for kind, param, ok in zip(run["kinds"], run["params"], run["success"]):
                hits = counts.setdefault(tile_label(kind, param), {}).setdefault(row, [0, 0])
                hits[0] += int(ok)
                hits[1] += 1
        lines = [f"| {world} tile | " + " | ".join(rows) + " |", "|---" * (len(rows) + 1) + "|"]
        for label in sorted(counts):
            cells = ["-" if r not in counts[label] else "%d/%d" % tuple(counts[label][r]) for r in rows]
            lines.append(f"| {label} | " + " | ".join(cells) + " |")
        tables.append("\n".join(lines))
    return "\n\n".join(tables)


@dataclasses.dataclass(frozen=True)
class Benchmark:
    """What one navigate call runs: the episodes' world, tiles and goals, the simulator and the planner.

    goals: [n, 2] world m, the tiles' goals with the benchmark's jitter; keys: [n] one planner key per
    episode; rows: row name -> MPPI config (the planner's, and its no-risk ablation where asked)."""

    world: World
    tiles: NavTiles
    goals: np.ndarray
    sim: rollout.Simulator
    planner: BenchmarkPlanner
    rows: dict
    replan_ticks: int
    keys: jax.Array

    def loop(self, row: str) -> ClosedLoop:
        return ClosedLoop(self.sim, planning_policy(self.planner.model, self.rows[row]), self.replan_ticks,
                          on_decide=self.planner.on_decide)

    def run(self, loop: ClosedLoop, row: str, lo: int, hi: int, cfg: BenchmarkConfig):
        """Episodes [lo, hi) of a row: (EpisodeResults, LoopResult)."""
        return run_episodes(loop, self.planner.model, self.rows[row], self.tiles.start_xy[lo:hi],
                            self.tiles.start_yaw[lo:hi], self.goals[lo:hi], self.keys[lo:hi], cfg)


def benchmark_world(name: str, seed: int, episodes: int) -> tuple[World, NavTiles]:
    """The planning world of `navigate --world name --seed seed --episodes episodes`: ceil(sqrt(episodes))^2
    tiles, one episode each."""
    return build_nav_world(name, seed, WorldConfig(nav_tiles_per_side=math.ceil(math.sqrt(episodes))))


def sampling_seed(args: NavigateArgs) -> int:
    """The seed of the planner's own draws: --sampling-seed, or --seed where it is not given."""
    return args.seed if args.sampling_seed is None else args.sampling_seed


def setup_benchmark(args: NavigateArgs, cfg: BenchmarkConfig = BenchmarkConfig(),
                    platform: Platform | None = None) -> Benchmark:
    """Builds the world, goals, simulator and planner of a navigate call (the same for every caller).
    platform: a platform object to drive instead of args.platform's (a learned one, which has no name of
    its own among the CLI's); the heuristic and the oracle only."""
    check_args(args)
    if platform is None:
        platform = planner_platform(args.planner, args.run, args.platform)
    elif args.planner in LEARNED:
        raise ValueError(f"setup_benchmark: planner {args.planner!r} drives its run's own platform; pass no "
                         "platform object")
    world, tiles = benchmark_world(args.world, args.seed, args.episodes)
    goals = jittered_goals(tiles.goal_xy[:args.episodes], np.random.default_rng(args.seed), cfg)
    sim = rollout.Simulator(platform, world, args.backend)
    planner = load_planner(args.planner, args.run, sim, args.oracle_perturbation, sampling_seed(args),
                           args.oracle_clones)
    risk_threshold = args.risk_threshold
    if args.fitted_threshold:
        if (risk_threshold := read_failure_threshold(args.run)) is None:
            raise ValueError(f"--fitted-threshold: {args.run} has no {THRESHOLD_FILE}; fit it first: "
                             f"python -m fdm_jax threshold --run {args.run} --val VALIDATION_DIR")
    mppi_cfg = planning_config(planner.mppi, population=args.population, iterations=args.iterations,
                               execute=args.execute, unsafe_plan=args.unsafe_plan, path_weight=args.path_weight,
                               risk_threshold=risk_threshold, risk_steps=args.risk_steps, risk_grade=args.risk_grade)
    base_key = jax.random.key(sampling_seed(args))
    keys = jax.vmap(lambda i: jax.random.fold_in(base_key, i))(jnp.arange(args.episodes))
    rows = {args.row or args.planner: mppi_cfg}
    if args.risk_ablation:
        rows[(args.row or args.planner) + NO_RISK_SUFFIX] = without_risk(mppi_cfg)
    return Benchmark(world, tiles, goals, sim, planner, rows,
                     args.replan_ticks or planner.replan_ticks or cfg.replan_ticks, keys)


def write_report(out: pathlib.Path, metrics: dict) -> None:
    """OUT/report.md: every row's table, successes by tile kind and every episode figure in OUT (each call
    adds its rows and figures to the same report)."""
    report = ["# Navigation benchmark", "", report_table(metrics), "", "## Success by tile kind", "",
              kind_table(metrics), ""]
    report += [f"![{p.name}]({p.name})" for p in sorted(out.glob("episode_*.png"))]
    write_bytes_atomic(out / "report.md", ("\n".join(report) + "\n").encode())


def navigate_main(args: NavigateArgs, cfg: BenchmarkConfig = BenchmarkConfig()) -> dict:
    """Runs the benchmark (module docstring); writes and returns metrics.json's content."""
    if args.arrival_speed is not None:
        cfg = dataclasses.replace(cfg, arrival_speed_mps=args.arrival_speed)
    bench, n = setup_benchmark(args, cfg), args.episodes
    tiles, planner = bench.tiles, bench.planner
    out = pathlib.Path(args.out)
    read_metrics(out / "metrics.json")  # a corrupt file is refused before any episode runs
    rows_done, runs_done, figures = {}, {}, []
    for row, row_cfg in bench.rows.items():
        loop = bench.loop(row)
        started = time.perf_counter()
        parts, first = [], None
        with tqdm.tqdm(total=n * cfg.timeout_s, unit="sim-s", desc=f"navigate {args.world}/{row}",
                       disable=None if args.progress else True, bar_format="{l_bar}{bar}| {n:.0f}/{total:.0f} sim-s") as bar:
            for lo in range(0, n, args.batch_envs):
                hi = min(lo + args.batch_envs, n)
                results, loop_result = bench.run(loop, row, lo, hi, cfg)
                bar.update((hi - lo) * cfg.timeout_s)
                parts.append(results)
                first = loop_result if first is None else first
        wall_s = time.perf_counter() - started
        results = EpisodeResults.concatenate(parts)
        rows_done[row] = benchmark_metrics(results)
        runs_done[row] = {
            "platform": bench.sim.platform.name, "backend": bench.sim.backend.name, "seed": args.seed,
            "sampling_seed": sampling_seed(args), "wall_s": round(wall_s, 2),
            "planner": args.planner, "population": row_cfg.population, "iterations": row_cfg.iterations,
            "replan_ticks": bench.replan_ticks, "execute": row_cfg.execute, "unsafe_plan": row_cfg.unsafe_plan,
            "path_weight": row_cfg.rewards.path_weight,
            "risk_threshold": row_cfg.rewards.risk_threshold, "risk_steps": row_cfg.rewards.risk_steps,
            "risk_grade": row_cfg.rewards.risk_grade,
            "arrival_speed_mps": cfg.arrival_speed_mps,
            "oracle_perturbation_mps": args.oracle_perturbation if args.planner == "oracle" else None,
            "oracle_clones": args.oracle_clones if args.planner == "oracle" else None,
            "run": None if args.run is None else str(args.run), "kinds": list(tiles.kind[:n]),
            "params": [float(p) for p in tiles.param[:n]],
            "success": results.success.tolist(), "failed": results.failed.tolist(),
            "final_distance": np.round(results.final_distance, 3).tolist(),
            "path_time": np.round(results.path_time, 2).tolist()}
        for env in range(min(args.plot_episodes, len(first.records["pos_world"]))):
            figures.append(plot_episode(out, bench.world, args.world, row, loop, planner.model.params, first,
                                         bench.keys, env, bench.goals[env], tiles.kind[env], results, cfg,
                                         candidates=planner.on_decide is None))
    out.mkdir(parents=True, exist_ok=True)
    # Calls for other worlds or planners may run at the same time into the same --out: the rows are merged
    # into the file as it is now, under a lock, never into the copy read when this call began.
    with open(out / ".metrics.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        metrics = read_metrics(out / "metrics.json")
        metrics["worlds"].setdefault(args.world, {}).update(rows_done)
        metrics["runs"].setdefault(args.world, {}).update(runs_done)
        write_json_atomic(out / "metrics.json", metrics)
        write_report(out, metrics)
    for row, m in rows_done.items():
        print(row_summary(args.world, row, m, runs_done[row]["wall_s"]))
    print(f"wrote {out / 'metrics.json'}, {out / 'report.md'} (every row's table) and {len(figures)} plots")
    return metrics
