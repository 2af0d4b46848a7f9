"""The paper's planning benchmark (table "planning_performance"): three planners on nav2d and nav3d,
plus the risk-term ablation of our planner, our planner with a per-step goal term beside the paper's
terminal one (row fdm_path_term) and, from medium scale on, the oracle planner (the simulator as the
model: the benchmark's upper bound, and which tiles the platform can solve at all).

    python experiments/navigation.py --scale demo   --out out          # after experiments/comparison.py (make navigate)
    python experiments/navigation.py --scale medium --out out/medium   # 32 episodes per planner and world
    python experiments/navigation.py --scale paper  --out out

Uses the runs that experiments/comparison.py trained (OUT/runs/fdm, OUT/runs/kim); writes
OUT/navigation/{metrics.json, report.md, PNGs}. Rows already in metrics.json are skipped, so an
interrupted run continues.
"""

from __future__ import annotations

import dataclasses
import pathlib
from typing import Literal

import tyro

from fdm_jax.plan.navigate import NavigateArgs, kind_table, navigate_main, read_metrics, report_table
from fdm_jax.plan.planners import LEARNED

WORLDS = ("nav2d", "nav3d")
PLANNERS = ("fdm", "kim", "heuristic")
EPISODES = {"demo": 6, "medium": 32, "paper": 80}
# The oracle simulates every candidate: about 20 CPU-minutes per 32 episodes, too slow for the demo.
WITH_ORACLE = {"demo": False, "medium": True, "paper": True}
# Our planner with a per-step goal term beside the paper's terminal one (RewardConfig.path_weight): at
# medium scale it lifts nav2d success from 9 to 78 % (experiments/results/medium); the paper's reward
# stays the default row.
PATH_TERM_ROW, PATH_WEIGHT = "fdm_path_term", 1.0


@dataclasses.dataclass(frozen=True)
class NavigationArgs:
    out: pathlib.Path = pathlib.Path("out")
    scale: Literal["demo", "medium", "paper"] = "demo"
    backend: Literal["auto", "mjx", "mujoco"] = "auto"
    seed: int = 0


def run_navigation(args: NavigationArgs) -> dict:
    out = args.out / "navigation"
    episodes = EPISODES[args.scale]
    planners = PLANNERS + (("oracle",) if WITH_ORACLE[args.scale] else ())
    for world in WORLDS:
        for planner in planners:
            done = read_metrics(out / "metrics.json").get("worlds", {}).get(world, {})
            if planner in done:
                continue
            run = args.out / "runs" / planner if planner in LEARNED else None
            navigate_main(NavigateArgs(world=world, planner=planner, out=out, run=run, episodes=episodes,
                                       batch_envs=episodes,
                                       backend="mujoco" if planner == "oracle" else args.backend, seed=args.seed,
                                       risk_ablation=planner == "fdm", progress=False))
        if PATH_TERM_ROW not in read_metrics(out / "metrics.json").get("worlds", {}).get(world, {}):
            navigate_main(NavigateArgs(world=world, planner="fdm", out=out, run=args.out / "runs" / "fdm",
                                       episodes=episodes, batch_envs=episodes, backend=args.backend, seed=args.seed,
                                       path_weight=PATH_WEIGHT, row=PATH_TERM_ROW, plot_episodes=1,
                                       progress=False))
    metrics = read_metrics(out / "metrics.json")
    print(report_table(metrics))
    print(kind_table(metrics))
    return metrics


if __name__ == "__main__":
    run_navigation(tyro.cli(NavigationArgs))
