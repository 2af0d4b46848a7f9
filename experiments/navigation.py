"""The paper's planning benchmark (table "planning_performance"): three planners on nav2d and nav3d,
plus the risk-term ablation of our planner, the planners with a per-step goal term beside the paper's
terminal one (rows PLANNER_path_term: ours at every scale, the baselines from medium scale on;
fdm_path_term_2hz[_risk03], ours with it replanning at 2 Hz [and a risk threshold of 0.3]; and
PLANNER_path_term_2hz_fitted for ours and Kim et al., at the run's validation-fitted failure threshold) and, from
medium scale on, the oracle planner (the simulator as the model: the benchmark's upper bound, and which
tiles the platform can solve at all).

    python experiments/navigation.py --scale demo   --out out          # after experiments/comparison.py (make navigate)
    python experiments/navigation.py --scale medium --out out/medium   # 32 episodes per planner and world
    python experiments/navigation.py --scale paper  --out out

One 32-episode row moves by up to 14 points between draws of the planner's samples alone, so from medium
scale on the rows that compare the planners (each with the per-step goal term: the heuristic, ours and
Kim et al. at 2 Hz with their fitted thresholds) also run DRAWS - 1 more draws (`navigate --sampling-seed
1001, 1002, ...`: the same tiles and goals, rows ROW_draw1, ...), and OUT/navigation/pooled.{json,md}
gives every row over its draws with intervals over tiles and its paired difference to the heuristic
(`experiments/pool_navigation.py`).

Uses the runs that experiments/comparison.py trained (OUT/runs/fdm, OUT/runs/kim); writes
OUT/navigation/{metrics.json, report.md, pooled.json, pooled.md, PNGs}. Rows already in metrics.json are
skipped, so an interrupted run continues.
"""

from __future__ import annotations

import dataclasses
import pathlib
from typing import Literal

import tyro

from fdm_jax.plan.navigate import NavigateArgs, kind_table, navigate_main, read_metrics, report_table
from fdm_jax.plan.planners import LEARNED

# A sibling in experiments/, on the path when this file runs as a script.
import pool_navigation

WORLDS = ("nav2d", "nav3d")
PLANNERS = ("fdm", "kim", "heuristic")
EPISODES = {"demo": 6, "medium": 32, "paper": 80}
# The oracle simulates every candidate: about 20 CPU-minutes per 32 episodes, too slow for the demo.
WITH_ORACLE = {"demo": False, "medium": True, "paper": True}
# The per-step goal term beside the paper's terminal one (RewardConfig.path_weight): at medium scale it
# lifts our nav2d success from 9 to 78 % (experiments/results/medium); the paper's reward stays the
# default row. The baselines get the same term from medium scale on, so the rows compare like with like.
PATH_TERM_SUFFIX, PATH_WEIGHT = "_path_term", 1.0
PATH_TERM_PLANNERS = {"demo": ("fdm",), "medium": PLANNERS, "paper": PLANNERS}
# Ours with the term, replanning at 2 Hz (the training data's command rate) instead of 10 Hz, and that
# with a risk threshold of 0.3 instead of 0.5 (the medium model under-predicts failures: of the windows it
# gives 0.3, about half fail, report/failure_prediction.png). At medium scale in nav2d: 84 and 94 %
# against 78 %, at a quarter of the compute.
SLOW_REPLAN_TICKS, LOW_RISK_THRESHOLD = 25, 0.3
WITH_TUNED_ROWS = {"demo": False, "medium": True, "paper": True}
# The same with the threshold fitted on the validation set (experiments/comparison.py fits it from medium
# scale on) instead of one chosen on the benchmark's own tiles.
FITTED_SUFFIX = "_path_term_2hz_fitted"
# Draws of the planners' samples per compared row (the first is --seed's own), and their sampling seeds.
DRAWS = {"demo": 1, "medium": 3, "paper": 3}
DRAW_SUFFIX, DRAW_SAMPLING_SEED = "_draw", 1000
COMPARED_ROWS = ("heuristic" + PATH_TERM_SUFFIX, "fdm" + FITTED_SUFFIX, "kim" + FITTED_SUFFIX)


@dataclasses.dataclass(frozen=True)
class Row:
    """One row of the benchmark: a planner with its reward's per-step goal weight, replanning period and
    risk threshold (None: the planner's own; fitted_threshold: the run's fitted one)."""

    planner: str
    name: str
    path_weight: float = 0.0
    replan_ticks: int | None = None
    risk_threshold: float | None = None
    fitted_threshold: bool = False
    draw: int = 0
    """Which draw of the planner's samples: 0 samples with --seed, k > 0 with DRAW_SAMPLING_SEED + k."""


@dataclasses.dataclass(frozen=True)
class NavigationArgs:
    out: pathlib.Path = pathlib.Path("out")
    scale: Literal["demo", "medium", "paper"] = "demo"
    backend: Literal["auto", "mjx", "mujoco"] = "auto"
    seed: int = 0


def benchmark_rows(scale: str) -> list[Row]:
    """Every row at this scale, the slow oracle last."""
    rows = [Row(p, p) for p in PLANNERS]
    rows += [Row(p, p + PATH_TERM_SUFFIX, PATH_WEIGHT) for p in PATH_TERM_PLANNERS[scale]]
    if WITH_TUNED_ROWS[scale]:
        rows += [Row("fdm", "fdm_path_term_2hz", PATH_WEIGHT, SLOW_REPLAN_TICKS),
                 Row("fdm", "fdm_path_term_2hz_risk03", PATH_WEIGHT, SLOW_REPLAN_TICKS, LOW_RISK_THRESHOLD)]
        rows += [Row(p, p + FITTED_SUFFIX, PATH_WEIGHT, SLOW_REPLAN_TICKS, fitted_threshold=True) for p in LEARNED]
    rows += [dataclasses.replace(row, name=row.name + suffix, draw=k)
             for k, suffix in enumerate(draw_suffixes(scale), 1) for row in rows if row.name in COMPARED_ROWS]
    return rows + ([Row("oracle", "oracle")] if WITH_ORACLE[scale] else [])


def draw_suffixes(scale: str) -> tuple[str, ...]:
    """The row-name suffixes of draws 1, 2, ... at this scale."""
    return tuple(f"{DRAW_SUFFIX}{k}" for k in range(1, DRAWS[scale]))


def run_navigation(args: NavigationArgs) -> dict:
    out = args.out / "navigation"
    episodes = EPISODES[args.scale]
    for world in WORLDS:
        for row in benchmark_rows(args.scale):
            if row.name in read_metrics(out / "metrics.json").get("worlds", {}).get(world, {}):
                continue
            run = args.out / "runs" / row.planner if row.planner in LEARNED else None
            navigate_main(NavigateArgs(world=world, planner=row.planner, out=out, run=run, episodes=episodes,
                                       batch_envs=episodes,
                                       backend="mujoco" if row.planner == "oracle" else args.backend, seed=args.seed,
                                       sampling_seed=DRAW_SAMPLING_SEED + row.draw if row.draw else None,
                                       risk_ablation=row.name == "fdm", path_weight=row.path_weight, row=row.name,
                                       replan_ticks=row.replan_ticks, risk_threshold=row.risk_threshold,
                                       fitted_threshold=row.fitted_threshold,
                                       plot_episodes=0 if row.draw else 1 if row.name != row.planner else 3,
                                       progress=False))
    metrics = read_metrics(out / "metrics.json")
    print(report_table(metrics))
    print(kind_table(metrics))
    if DRAWS[args.scale] > 1:
        write_pooled(out, metrics, draw_suffixes(args.scale))
    return metrics


def write_pooled(out: pathlib.Path, metrics: dict, draws: tuple[str, ...]) -> dict:
    """OUT/pooled.{json,md}: the rows over their draws, each paired with the heuristic on the same tiles."""
    pooled = {"draws": list(draws), **pool_navigation.pool({out: metrics}, COMPARED_ROWS[0], draws)}
    print(pool_navigation.write_pooled(out, pooled, f"# Navigation over {1 + len(draws)} draws of the "
                                                    "planners' samples\n\n"))
    return pooled


if __name__ == "__main__":
    run_navigation(tyro.cli(NavigationArgs))
