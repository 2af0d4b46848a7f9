"""The paper's model comparison (tables "methods_env" and "model_ablations") end to end.

    python experiments/comparison.py --scale demo   --out out          # minutes on a 2-core CPU (make eval)
    python experiments/comparison.py --scale medium --out out/medium   # about 100k windows, hours (make medium)
    python experiments/comparison.py --scale paper  --out out          # the paper's sizes (GPU hours)

Steps: collect training data on the training world, collect one test set per test world (seeds never
used for training), train our FDM, the Kim et al. baseline and the three input ablations on the same
data, then evaluate everything (and constant velocity) on every test set. With rounds (medium, paper)
our FDM trains in collect-then-train rounds with a growing planner share, and Kim et al. and the
ablations train on the union of the rounds' data without rounds; every run's failure threshold is then
fitted on the rounds' validation set (`python -m fdm_jax threshold`), and the report gives F1 there beside
the paper's 0.5. At medium scale, FDMs trained on about
3k and 30k windows of the same data give a data-scaling curve (OUT/report/scaling.json), and our FDM is
trained once more, from scratch, on the union of the rounds' data at a lower learning rate and selected on
the rounds' validation set (`runs/fdm_union_lr`, evaluated with Kim et al. into OUT/report_union_lr): the
rounds overfit early, and this run predicts better. Every step is
skipped when its output is already complete, so an interrupted run continues where it stopped; wall-clock
per stage goes to OUT/report/stages.json.
"""

from __future__ import annotations

import dataclasses
import json
import math
import pathlib
import subprocess
import time
from typing import Literal

import tyro

from fdm_jax.data.collect import CollectArgs, collect_main
from fdm_jax.eval.report import METHODS_ENV, EvalArgs, eval_main, metrics_table
from fdm_jax.eval.threshold import NoFailingWindowsError, ThresholdArgs, threshold_main
from fdm_jax.eval.plots import training_curves_figure
from fdm_jax.io import png_bytes, write_bytes_atomic, write_json_atomic
from fdm_jax.models.runs import THRESHOLD_FILE, read_history
from fdm_jax.train.cli import TrainArgs, train_main

TEST_WORLDS = ("plane", "2d", "2d3d", "3d")
ABLATIONS = ("no_state", "no_proprio", "no_height_scan")
# Test worlds are built from seeds far from every training seed (training rounds use seed, seed + 1, ...).
TEST_SEED_OFFSET = 1_000


@dataclasses.dataclass(frozen=True)
class Scale:
    train_envs: int
    train_seconds: float
    rounds: int
    test_envs: int
    test_seconds: float
    epochs: int
    batch_size: int
    scaling: tuple[int, ...] = ()  # training windows of the smaller FDMs of the data-scaling curve
    # A scaling run trains in batches of `scaling_batch` for at least `scaling_min_steps` optimiser steps, so
    # a small run is not judged after a dozen steps of 2048; its best-validation checkpoint guards the long
    # small runs against overfitting.
    scaling_batch: int = 256
    scaling_min_steps: int = 400
    # With rounds: also train the FDM once, for `epochs`, on their union at this learning rate.
    union_lr: float | None = None


SCALES = {
    # A few thousand windows: small batches give enough optimiser steps in a few minutes per model.
    "demo": Scale(train_envs=256, train_seconds=30.0, rounds=0, test_envs=64, test_seconds=20.0, epochs=12,
                  batch_size=128),
    # About 100k training windows in 4 rounds of 2500 envs x 20 s, 8 epochs per round; test sets of about
    # 2.5k windows per world. About 5 h on a 2-core CPU with the ablations, the scaling curve and the union
    # run (experiments/results/medium/README.md).
    "medium": Scale(train_envs=2_500, train_seconds=20.0, rounds=4, test_envs=256, test_seconds=20.0, epochs=8,
                    batch_size=2048, scaling=(3_000, 30_000), union_lr=1e-3),
    # docs/reference.md: 15 rounds of 80k windows (10k envs), 8 epochs per round; 50k test windows per world.
    "paper": Scale(train_envs=10_000, train_seconds=20.0, rounds=15, test_envs=6_000, test_seconds=20.0, epochs=8,
                   batch_size=2048),
}


@dataclasses.dataclass(frozen=True)
class ComparisonArgs:
    out: pathlib.Path = pathlib.Path("out")
    scale: Literal["demo", "medium", "paper"] = "demo"
    platform: str = "quadruped"
    backend: Literal["auto", "mjx", "mujoco"] = "auto"
    seed: int = 0
    ablations: bool = True
    """Also train and evaluate the three input ablations."""


def _complete(path: pathlib.Path, marker: str) -> bool:
    return (path / marker).exists()


def _preset(args: ComparisonArgs) -> str:
    """The collect / train preset of a scale (medium sets every size itself, on the demo preset)."""
    return "paper" if args.scale == "paper" else "demo"


class Stages:
    """Wall-clock seconds and the commits that ran each stage, kept in OUT/report/stages.json across
    sittings ({"seconds": {stage: s}, "commits": {stage: [commit, ...]}}; a stage skipped as complete keeps
    what it had when it ran). A stage is recorded when it completes, with the time of the sitting that
    completed it: a sitting stopped inside a stage records nothing for it, so a long stage resumed across
    sittings (training, collection) shows only its last sitting's time."""

    def __init__(self, path: pathlib.Path):
        self.path = path
        stored = json.loads(path.read_text()) if path.exists() else {}
        if stored and "seconds" not in stored:  # the first format: seconds only
            stored = {"seconds": stored, "commits": {}}
        self.seconds = stored.get("seconds", {})
        self.commits = stored.get("commits", {})

    def record(self, name: str, seconds: float) -> None:
        self.seconds[name] = round(seconds + self.seconds.get(name, 0.0), 1)
        commits = self.commits.setdefault(name, [])
        if _commit() not in commits:
            commits.append(_commit())
        write_json_atomic(self.path, {"seconds": self.seconds, "commits": self.commits})

    def run(self, name: str, done: bool, fn) -> None:
        if done:
            return
        started = time.perf_counter()
        fn()
        self.record(name, time.perf_counter() - started)

    def all_commits(self) -> str:
        """Every commit that ran a stage, in the order they first did."""
        seen = ", ".join(dict.fromkeys(c for commits in self.commits.values() for c in commits)) or _commit()
        unrecorded = [name for name in self.seconds if not self.commits.get(name)]
        return seen + (f" (and unrecorded ones for {len(unrecorded)} stages run before commits were kept)"
                       if unrecorded else "")


def collect(args: ComparisonArgs, stages: Stages, world: str, out: pathlib.Path, envs: int, seconds: float,
            seed: int) -> None:
    stages.run(f"collect {out.name}", _complete(out, "metadata.json"), lambda: collect_main(CollectArgs(
        platform=args.platform, world=world, out=out, envs=envs, seconds=seconds, backend=args.backend, seed=seed,
        preset=_preset(args), resume=out.exists())))


def train(args: ComparisonArgs, scale: Scale, stages: Stages, out: pathlib.Path,
          train_data: tuple[pathlib.Path, ...], model: str, ablation: str = "none",
          max_windows: int | None = None, batch_size: int | None = None, epochs: int | None = None,
          lr: float | None = None, val: tuple[pathlib.Path, ...] = ()) -> None:
    if batch_size is None and model == "fdm":  # Kim et al. keep their own batch size
        batch_size = scale.batch_size
    stages.run(f"train {out.name}", _complete(out, "metrics.json"), lambda: train_main(TrainArgs(
        out=out, data=train_data, val=val, model=model, ablation=ablation, preset=_preset(args),
        epochs=epochs or scale.epochs, batch_size=batch_size, lr=lr, seed=args.seed, resume=out.exists(),
        max_windows=max_windows)))


def train_data(args: ComparisonArgs, scale: Scale, stages: Stages) -> tuple[pathlib.Path, ...]:
    """One collection at demo scale; with rounds our FDM trains in collect-then-train rounds and the
    other models train on the union of those rounds' data."""
    if not scale.rounds:
        out = args.out / "data" / "train"
        collect(args, stages, "train", out, scale.train_envs, scale.train_seconds, args.seed)
        return (out,)
    run = args.out / "runs" / "fdm"
    stages.run("train fdm (rounds, with their collection)", _complete(run, "metrics.json"), lambda: train_main(
        TrainArgs(out=run, rounds=scale.rounds, platform=args.platform, envs=scale.train_envs,
                  seconds=scale.train_seconds, backend=args.backend, preset=_preset(args), epochs=scale.epochs,
                  batch_size=scale.batch_size, seed=args.seed, resume=run.exists())))
    return tuple(sorted((run / "rounds").glob("round_*"), key=lambda path: int(path.name.split("_")[1])))


def fit_threshold(run: pathlib.Path, validation: pathlib.Path) -> None:
    """The run's failure threshold fitted on the rounds' validation set (random commands on a world of its
    own seed); a set without failures (tiny scales) leaves the run at the paper's 0.5."""
    try:
        threshold_main(ThresholdArgs(run=run, val=validation))
    except NoFailingWindowsError as err:
        print(f"threshold {run.name}: not fitted, {err}")


def _commit() -> str:
    """The checkout's commit, marked +dirty where tracked files differ from it."""
    def git(*args):
        return subprocess.run(["git", *args], capture_output=True, text=True, cwd=pathlib.Path(__file__).parent,
                              check=True).stdout.strip()
    try:
        return git("rev-parse", "--short", "HEAD") + ("+dirty" if git("status", "--porcelain", "-uno") else "")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def scaling_schedule(scale: Scale, windows: int) -> tuple[int, int]:
    """(batch size, epochs) of the data-scaling run on `windows` windows."""
    return scale.scaling_batch, max(scale.epochs, math.ceil(scale.scaling_min_steps * scale.scaling_batch / windows))


def scaling_curve(args: ComparisonArgs, scale: Scale, stages: Stages, training, tests, full: dict) -> dict:
    """Final error and F1 per world of FDMs trained on about `scale.scaling` windows and on everything."""
    curve = {}
    for size in scale.scaling:
        run = args.out / "runs" / f"fdm_{size}_windows"
        batch_size, epochs = scaling_schedule(scale, size)
        train(args, scale, stages, run, training, "fdm", max_windows=size, batch_size=batch_size, epochs=epochs)
        report = args.out / "report" / "scaling" / run.name
        stages.run(f"eval {run.name}", _complete(report, "metrics.json"),
                   lambda run=run, report=report: eval_main(EvalArgs(run=(run,), test=tests, out=report,
                                                                     const_vel=False)))
        curve[run.name] = json.loads((report / "metrics.json").read_text())
    curve["fdm"] = full
    table = {name: {"training_windows": _training_windows(args.out / "runs" / name),
                    "worlds": {w: {"final_error_mean": m["worlds"][w]["fdm"]["final_error_mean"],
                                   "final_error_mean_ci95": m["worlds"][w]["fdm"].get("final_error_mean_ci95"),
                                   "f1": m["worlds"][w]["fdm"]["f1"], "f1_ci95": m["worlds"][w]["fdm"].get("f1_ci95")}
                               for w in m["worlds"]}}
             for name, m in curve.items()}
    write_json_atomic(args.out / "report" / "scaling.json", table)
    histories = {f"{row['training_windows']:,} windows": read_history(args.out / "runs" / name)
                 for name, row in table.items()}
    write_bytes_atomic(args.out / "report" / "scaling_curves.png", png_bytes(training_curves_figure(histories)))
    return table


def _training_windows(run: pathlib.Path) -> int:
    """Training windows of a finished run (its last metrics line)."""
    return int(read_history(run)[-1]["train_windows"])


def run_comparison(args: ComparisonArgs) -> dict:
    scale = SCALES[args.scale]
    data, runs = args.out / "data", args.out / "runs"
    stages = Stages(args.out / "report" / "stages.json")
    training = train_data(args, scale, stages)
    tests = []
    for i, world in enumerate(TEST_WORLDS):
        tests.append(data / f"test_{world}")
        collect(args, stages, world, tests[-1], scale.test_envs, scale.test_seconds,
                args.seed + TEST_SEED_OFFSET + i)
    trained = [("fdm", "none"), ("kim", "none")] + ([("fdm", a) for a in ABLATIONS] if args.ablations else [])
    run_dirs = []
    for model, ablation in trained:
        run_dirs.append(runs / (model if ablation == "none" else ablation))
        if run_dirs[-1] != runs / "fdm" or not scale.rounds:
            train(args, scale, stages, run_dirs[-1], training, model, ablation)
    validation = runs / "fdm" / "rounds" / "validation"
    if scale.rounds:
        for run in run_dirs:
            stages.run(f"threshold {run.name}", (run / THRESHOLD_FILE).exists(),
                       lambda run=run: fit_threshold(run, validation))
    metrics = evaluate(args, stages, "report", tuple(run_dirs), tuple(tests), scale.rounds)
    if scale.rounds and scale.union_lr is not None:
        union = runs / "fdm_union_lr"
        train(args, scale, stages, union, training, "fdm", lr=scale.union_lr, val=(validation,))
        stages.run(f"threshold {union.name}", (union / THRESHOLD_FILE).exists(),
                   lambda: fit_threshold(union, validation))
        evaluate(args, stages, "report_union_lr", (union, runs / "kim"), tuple(tests), 0)
    if scale.scaling:
        metrics["scaling"] = scaling_curve(args, scale, stages, training, tuple(tests), metrics)
    metrics.update(training_windows=metrics["scale"]["training_windows"], rounds=scale.rounds,
                   commit=stages.all_commits(), stage_wall_s=stages.seconds)
    write_json_atomic(args.out / "report" / "metrics.json", metrics)
    return metrics


def evaluate(args: ComparisonArgs, stages: Stages, report: str, run_dirs: tuple[pathlib.Path, ...],
             tests: tuple[pathlib.Path, ...], rounds: int) -> dict:
    """Evaluate ``run_dirs`` (the FDM first) and constant velocity on ``tests`` into OUT/``report``; run again
    at every call, so the stage's time is the last call's."""
    context = {"name": args.scale, "training_windows": _training_windows(run_dirs[0]), "rounds": rounds,
               "commit": stages.all_commits(), "stage_wall_s": stages.seconds}
    started = time.perf_counter()
    metrics = eval_main(EvalArgs(run=run_dirs, test=tests, out=args.out / report), scale=context)
    stage = "eval" if report == "report" else f"eval {report}"
    stages.seconds.pop(stage, None)
    stages.commits.pop(stage, None)
    stages.record(stage, time.perf_counter() - started)
    return metrics


if __name__ == "__main__":
    metrics = run_comparison(tyro.cli(ComparisonArgs))
    print(metrics_table(metrics["worlds"], METHODS_ENV, "Method"))
