"""`python -m fdm_jax navigate`: the closed-loop navigation benchmark (paper, Planning Performance).

Episodes (`fdm_jax.plan.episodes`) of a planner (`fdm_jax.plan.planners`) in the loop with simulated
robots (`fdm_jax.plan.closed_loop`), batched. Outputs in --out: metrics.json ({"worlds": {W: {PLANNER:
{success_rate, mpl_success, mpl_all, mpt_success, mpt_all, episodes}}}, "runs": ...; results of earlier
calls with other worlds or planners are kept), report.md (the table), and PNGs of a few episodes
(`fdm_jax.plan.figures`): the executed path and, at a few planning events, the sampled candidates
coloured by reward over the height map.
"""

from __future__ import annotations

import dataclasses
import json
import math
import pathlib
import time

import jax
import jax.numpy as jnp
import numpy as np
import tqdm

from fdm_jax import paper
from fdm_jax.io import write_bytes_atomic, write_json_atomic
from fdm_jax.plan.closed_loop import ClosedLoop, planning_policy
from fdm_jax.plan.episodes import BenchmarkConfig, EpisodeResults, benchmark_metrics, jittered_goals, run_episodes
from fdm_jax.plan.figures import plot_episode
from fdm_jax.plan.planners import PLANNERS, load_planner, without_risk
from fdm_jax.robots import PLATFORM_NAMES
from fdm_jax.sim import rollout
from fdm_jax.sim.backends import BACKEND_NAMES
from fdm_jax.terrain import WorldConfig, build_nav_world
from fdm_jax.terrain.worlds import NAV_KINDS

NO_RISK_SUFFIX = "_no_risk"
METRIC_KEYS = ("success_rate", "success_ci95", "mpl_success", "mpl_all", "mpt_success", "mpt_all", "episodes")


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
    lines = ["| world | planner | episodes | success (%) [95 % Wilson] | paper (%) | MPL suc. (m) | MPL all (m) | "
             "MPT suc. (s) | MPT all (s) |", "|---|---|---|---|---|---|---|---|---|"]
    for world, planners in sorted(metrics["worlds"].items()):
        for planner, m in sorted(planners.items()):
            rate = None if m["success_rate"] is None else 100 * m["success_rate"]
            ci = m.get("success_ci95")
            interval = "" if not ci else f" [{100 * ci[0]:.1f}, {100 * ci[1]:.1f}]"
            lines.append(f"| {world} | {planner} | {m['episodes']} | {_fmt(rate, 1)}{interval} | "
                         f"{paper.success(world, planner)} | {_fmt(m['mpl_success'])} | "
                         f"{_fmt(m['mpl_all'])} | {_fmt(m['mpt_success'])} | {_fmt(m['mpt_all'])} |")
    return "\n".join(lines)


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
                       disable=None if args.progress else True, bar_format="{l_bar}{bar}| {n:.0f}/{total:.0f} sim-s") as bar:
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
            figures.append(plot_episode(out, world, args.world, row, loop, model.params, first, keys, env,
                                         goals[env], tiles.kind[env], results, cfg))
    out.mkdir(parents=True, exist_ok=True)
    write_json_atomic(out / "metrics.json", metrics)
    report = ["# Navigation benchmark", "", report_table(metrics), ""] + [f"![{name}]({name})" for name in figures]
    write_bytes_atomic(out / "report.md", ("\n".join(report) + "\n").encode())
    print(report_table(metrics))
    print(f"wrote {out / 'metrics.json'}, {out / 'report.md'} and {len(figures)} plots")
    return metrics
