"""Fine-tuning the FDM on its planner's own candidates, and navigating with it (results README, "Training on
the planner's own candidates").

    python experiments/candidate_training.py --scale medium --out OUT   # OUT/runs/fdm: a rounds model

Random-command windows never label the commands a planner weighs from the states it leads its robot into;
the committed medium model over-flags them on slopes and stalls there. Starting from OUT/runs/fdm (the
rounds run, with its fitted failure threshold):
1. nav3d validation windows (OUT/data/nav3d_val): random and planner-driven commands on a nav3d world of
   its own seed, beside the rounds' validation set for checkpoint selection;
2. candidate windows: the committed model's tuned nav3d row on the tile sets TRAIN_TILE_SETS, every
   planning event probed (`experiments/candidates.py`, one simulated clone per candidate), each probed
   candidate a training window (OUT/data/candidates_sS);
3. OUT/runs/fdm_candidates: `train --init runs/fdm --lr 1e-4` (the rounds trained at 3e-3) on the last
   round plus the candidate windows;
4. the risk threshold to plan with, chosen on the validation tile set's probes (the committed model's
   planner, pushed clones): the highest of THRESHOLDS whose pick (`candidates.py`) fails under the oracle
   at most PICK_FAIL_BUDGET of the time. The validation-fitted threshold of random windows is not the
   one: the fine-tune has learned that the planner's candidates fail less often;
5. the navigation rows fdm_candidates_path_term_2hz in nav2d and nav3d (OUT/navigation, tile set 0), and
   the same with `--unsafe-plan least_risky` (ROW_least_risky: where the plan to execute is one the model
   rates risky, the least risky candidate instead).
Every stage is skipped when its output is complete, so an interrupted run continues; the tile sets are
never the benchmark's (0-7) and the validation set (100) is not a training one.
"""

from __future__ import annotations

import dataclasses
import pathlib
import shutil
from typing import Literal

import tyro

from fdm_jax import configure_runtime
from fdm_jax.data.collect import CollectArgs, collect_main
from fdm_jax.data.storage import read_json
from fdm_jax.io import write_json_atomic
from fdm_jax.plan.driven import collection_rollout
from fdm_jax.plan.episodes import BenchmarkConfig
from fdm_jax.plan.navigate import NavigateArgs, navigate_main, read_metrics
from fdm_jax.pipeline.stages import Stages
from fdm_jax.train.cli import TrainArgs, train_main

# Siblings in experiments/, on the path when this file runs as a script.
import candidates as candidates_lib

TRAIN_TILE_SETS = (200, 201)
VALIDATION_TILE_SET = 100
NAV3D_VALIDATION_SEED = 5_001
THRESHOLDS = (0.05, 0.075, 0.1, 0.15, 0.2, 0.3)
PICK_FAIL_BUDGET = 0.05
# The committed model's tuned planner row (the medium navigation row fdm_path_term_2hz_fitted).
PATH_WEIGHT, REPLAN_TICKS = 1.0, 25
ROW = "fdm_candidates_path_term_2hz"
ROWS = {ROW: "execute", ROW + "_least_risky": "least_risky"}  # row name -> MPPIConfig.unsafe_plan


@dataclasses.dataclass(frozen=True)
class Scale:
    episodes: int  # per tile set, probed and navigated
    candidates: int  # probed per planning event
    validation_every: int  # probe every N-th event of the validation tile set...
    validation_clones: int  # ...with this many pushed clones per candidate
    val_envs: int
    val_seconds: float
    val_windows_per_env_s: float  # denser than training's 0.4: a short collection still gives enough windows
    epochs: int
    batch_size: int
    lr: float


SCALES = {
    # About 20k candidate windows per tile set (15 min each on a core), 62k windows to fine-tune on (13 min).
    "medium": Scale(episodes=32, candidates=24, validation_every=4, validation_clones=4, val_envs=16,
                    val_seconds=120.0, val_windows_per_env_s=1.0, epochs=4, batch_size=2048, lr=1e-4),
}


@dataclasses.dataclass(frozen=True)
class CandidateTrainingArgs:
    out: pathlib.Path = pathlib.Path("out/medium")
    """A medium output whose runs/fdm is the rounds model to fine-tune (with rounds/ and a fitted threshold),
    as the committed medium results were laid out."""
    scale: Literal["medium"] = "medium"
    backend: Literal["auto", "mjx", "mujoco"] = "auto"
    seed: int = 0
    """Training seed of the fine-tune."""
    allow_dirty: bool = False
    """Run stages from a checkout with uncommitted changes (recorded as +dirty)."""


def _tuned_probe_args(run: pathlib.Path, out: pathlib.Path, seed: int, scale: Scale, **settings):
    return candidates_lib.CandidateArgs(run=run, out=out, world="nav3d", episodes=scale.episodes,
                                        batch_envs=scale.episodes, seed=seed, path_weight=PATH_WEIGHT,
                                        replan_ticks=REPLAN_TICKS, fitted_threshold=True,
                                        candidates=scale.candidates, **settings)


def probe(stages: Stages, name: str, args, cfg: BenchmarkConfig) -> dict:
    """Runs `candidates.py` with args unless its candidates.json (written last) exists; a stage stopped
    before that starts again (its half-written windows removed)."""
    done = (args.out / "candidates.json").exists()
    if not done and args.windows is not None and args.windows.exists():
        shutil.rmtree(args.windows)
    stages.run(name, done, lambda: candidates_lib.main(args, cfg))
    return read_json(args.out / "candidates.json")


def choose_threshold(sweep: dict, budget: float = PICK_FAIL_BUDGET) -> float:
    """The highest threshold of a `candidates.py --thresholds` sweep ({"0.1": scores, ...}) whose pick fails
    at most `budget` of the time (the lowest if none does): the most progress the planner's rule makes
    while its picks stay as safe as the budget asks (pick progress grows with the threshold)."""
    within = [float(t) for t, s in sweep.items() if s["pick_fails"] is not None and s["pick_fails"] <= budget]
    return max(within) if within else min(float(t) for t in sweep)


def run_candidate_training(args: CandidateTrainingArgs, cfg: BenchmarkConfig = BenchmarkConfig()) -> dict:
    """Runs the stages (module docstring); returns the chosen risk threshold and the two navigation rows.
    cfg: the episodes' settings (probes and navigation alike)."""
    scale = SCALES[args.scale]
    base, tuned = args.out / "runs" / "fdm", args.out / "runs" / "fdm_candidates"
    stages = Stages(args.out / "report" / "stages.json", args.allow_dirty)
    nav3d_val = args.out / "data" / "nav3d_val"
    stages.run("collect nav3d_val", (nav3d_val / "metadata.json").exists(), lambda: collect_main(CollectArgs(
        platform="quadruped_scripted", world="nav3d", out=nav3d_val, envs=scale.val_envs, seconds=scale.val_seconds,
        windows_per_env_s=scale.val_windows_per_env_s, backend=args.backend, seed=NAV3D_VALIDATION_SEED,
        planner_share=0.4, planner_run=base, resume=nav3d_val.exists(), progress=False),
        rollout_for=collection_rollout))
    windows = []
    for tile_set in TRAIN_TILE_SETS:
        windows.append(args.out / "data" / f"candidates_s{tile_set}")
        probe(stages, f"probe candidates_s{tile_set}", _tuned_probe_args(
            base, args.out / "candidates" / f"probes_s{tile_set}", tile_set, scale, every=1, clones=1,
            windows=windows[-1]), cfg)
    last_round = sorted((base / "rounds").glob("round_*"))[-1]
    stages.run(f"train {tuned.name}", (tuned / "metrics.json").exists(), lambda: train_main(TrainArgs(
        out=tuned, init=base, data=(last_round, *windows), val=(base / "rounds" / "validation", nav3d_val),
        lr=scale.lr, epochs=scale.epochs, batch_size=scale.batch_size, seed=args.seed, resume=tuned.exists(),
        progress=False)))
    validation = args.out / "candidates" / f"validation_s{VALIDATION_TILE_SET}"
    probe(stages, f"probe {validation.name}", _tuned_probe_args(
        base, validation, VALIDATION_TILE_SET, scale, every=scale.validation_every, clones=scale.validation_clones),
        cfg)
    rescored = probe(stages, f"score {tuned.name} on {validation.name}", candidates_lib.CandidateArgs(
        run=tuned, out=validation.with_name(f"{validation.name}_{tuned.name}"), probes=validation,
        thresholds=THRESHOLDS), cfg)
    threshold = choose_threshold(rescored["threshold_sweep"])
    choice = {"risk_threshold": threshold, "pick_fail_budget": PICK_FAIL_BUDGET, "probes": str(validation),
              "sweep": {t: {k: s[k] for k in ("pick_fails", "pick_progress_m", "blocked")}
                        for t, s in rescored["threshold_sweep"].items()}}
    write_json_atomic(args.out / "candidates" / "risk_threshold.json", choice)
    navigation = args.out / "navigation"
    for world in ("nav2d", "nav3d"):
        for row, unsafe_plan in ROWS.items():
            done = row in read_metrics(navigation / "metrics.json").get("worlds", {}).get(world, {})
            stages.run(f"navigate {world} {row}", done, lambda world=world, row=row, unsafe_plan=unsafe_plan:
                       navigate_main(NavigateArgs(
                           world=world, planner="fdm", run=tuned, out=navigation, episodes=scale.episodes,
                           batch_envs=scale.episodes, backend=args.backend, path_weight=PATH_WEIGHT,
                           replan_ticks=REPLAN_TICKS, risk_threshold=threshold, unsafe_plan=unsafe_plan, row=row,
                           plot_episodes=1, progress=False), cfg))
    metrics = read_metrics(navigation / "metrics.json")
    return {"risk_threshold": threshold,
            "rows": {w: {row: metrics["worlds"][w][row] for row in ROWS} for w in ("nav2d", "nav3d")}}


if __name__ == "__main__":
    configure_runtime()
    result = run_candidate_training(tyro.cli(CandidateTrainingArgs))
    for world, rows in result["rows"].items():
        for name, row in rows.items():
            print(f"{world} {name} at risk threshold {result['risk_threshold']:g}: success "
                  f"{100 * row['success_rate']:.1f} %, failed {100 * row['failure_rate']:.1f} %, "
                  f"timed out {100 * row['timeout_rate']:.1f} %")
