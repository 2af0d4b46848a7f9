"""The steps every pipeline stage is made of: where a scale's outputs go (`Layout`), one collection, one
training run, the learning-rate sweep and its selection on validation loss, a run's failure threshold, one
navigation row on one tile set and a row's tile sets pooled."""

from __future__ import annotations

import dataclasses
import json
import pathlib

from fdm_jax.data.collect import CollectArgs, collect_main
from fdm_jax.eval.threshold import NoFailingWindowsError, ThresholdArgs, threshold_main
from fdm_jax.models.runs import THRESHOLD_FILE
from fdm_jax.pipeline.config import PlannerSettings, ScaleConfig
from fdm_jax.pipeline.stages import Stages
from fdm_jax.plan.episodes import BenchmarkConfig
from fdm_jax.plan.navigate import NavigateArgs, navigate_main, read_metrics
from fdm_jax.plan.pooled import pool_row, tile_set
from fdm_jax.train.cli import TrainArgs, train_main
from fdm_jax.train.families import get_training_family

SUMMARY = "metrics.json"  # a finished run's summary (train_main)


@dataclasses.dataclass(frozen=True)
class Layout:
    """Where a scale's outputs go under OUT (module docstring)."""

    out: pathlib.Path

    @property
    def data(self) -> pathlib.Path:
        return self.out / "data"

    @property
    def runs(self) -> pathlib.Path:
        return self.out / "runs"

    @property
    def tuning(self) -> pathlib.Path:
        return self.out / "navigation" / "tuning"

    @property
    def reporting(self) -> pathlib.Path:
        return self.out / "reporting"

    @property
    def opened(self) -> pathlib.Path:
        """Written when the scoring stage first opens the reporting sets."""
        return self.reporting / "OPENED"


def preset(cfg: ScaleConfig) -> str:
    return "paper" if cfg.name == "paper" else "demo"


def collect(cfg: ScaleConfig, stages: Stages, world: str, out: pathlib.Path, envs: int, seconds: float, seed: int,
            backend: str, progress: bool, **fields) -> pathlib.Path:
    """One collection of the scale's platform into `out` (fields: other `CollectArgs`, e.g. reality or platform)."""
    args = dict(platform=cfg.platform, world=world, out=out, envs=envs, seconds=seconds, backend=backend, seed=seed,
                preset=preset(cfg), resume=out.exists(), progress=progress)
    stages.run(f"collect {out.name}", (out / "metadata.json").exists(),
               lambda: collect_main(CollectArgs(**{**args, **fields})))
    return out


def train(cfg: ScaleConfig, stages: Stages, out: pathlib.Path, data: tuple[pathlib.Path, ...],
          val: tuple[pathlib.Path, ...], family: str, lr: float, ablation: str = "none",
          progress: bool = True) -> pathlib.Path:
    stages.run(f"train {out.name}", (out / SUMMARY).exists(), lambda: train_main(TrainArgs(
        out=out, data=data, val=val, model=family, ablation=ablation, preset=preset(cfg), epochs=cfg.epochs,
        batch_size=cfg.batch_size if family == "fdm" else None, lr=lr, seed=0, resume=out.exists(),
        progress=progress)))
    return out


def learning_rates(family: str, factors: tuple[float, ...]) -> tuple[float, ...]:
    """A sweep of one family: factors (e.g. the scale's `lr_factors`) times the family's default rate."""
    default = get_training_family(family).default_learning_rate
    return tuple(float(f"{default * factor:.3g}") for factor in factors)


def select_runs(candidates: dict[str, list[pathlib.Path]]) -> dict:
    """family -> {"chosen": run, "val_loss": {run: best validation loss}}: the lowest validation loss wins."""
    selection = {}
    for family, runs in candidates.items():
        losses = {str(run): json.loads((run / SUMMARY).read_text())["best_val_loss"] for run in runs}
        selection[family] = {"chosen": min(losses, key=losses.get), "val_loss": losses}
    return selection


def fit_threshold(stages: Stages, run: pathlib.Path, validation: pathlib.Path) -> None:
    """The run's failure threshold with the best F1 on the validation set; one without failing windows (tiny
    scales) leaves the run at the paper's 0.5."""
    def fit():
        try:
            threshold_main(ThresholdArgs(run=run, val=validation))
        except NoFailingWindowsError as err:
            print(f"threshold {run.name}: not fitted, {err}")

    name = f"threshold {run.name}"
    stages.run(name, (run / THRESHOLD_FILE).exists() or stages.completed(name), fit)


def navigate_row(cfg: ScaleConfig, out: pathlib.Path, world: str, kind: str, run: pathlib.Path | None,
                 settings: PlannerSettings, seed: int, backend: str, row: str, timeout_s: float) -> None:
    """Row `row` (benchmark planner `kind` with `settings`, its model `run`'s platform) on the tile set of
    `seed` into OUT/metrics.json, unless it is there."""
    if row in read_metrics(out / "metrics.json").get("worlds", {}).get(world, {}):
        return
    nav = cfg.navigation
    navigate_main(NavigateArgs(
        world=world, planner=kind, out=out, run=run, episodes=nav.episodes, batch_envs=nav.episodes,
        backend="mujoco" if kind == "oracle" else backend, seed=seed, path_weight=settings.path_weight,
        replan_ticks=settings.replan_ticks, fitted_threshold=settings.threshold == "fitted", row=row,
        plot_episodes=0, progress=False), BenchmarkConfig(timeout_s=timeout_s))


def pooled_rows(dirs: list[pathlib.Path], world: str, rows: list[str]):
    """row -> `pooled.Episodes` of that row over the tile sets in `dirs`."""
    metrics = {d: read_metrics(d / "metrics.json") for d in dirs}
    return {row: pool_row([tile_set(m, d, world, row) for d, m in metrics.items()], row) for row in rows}
