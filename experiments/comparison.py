"""The paper's model comparison (tables "methods_env" and "model_ablations") end to end.

    python experiments/comparison.py --scale demo  --out out      # minutes on a 2-core CPU (make eval)
    python experiments/comparison.py --scale paper --out out      # the paper's sizes (GPU hours)

Steps: collect training data on the training world, collect one test set per test world (seeds never
used for training), train our FDM, the Kim et al. baseline and the three input ablations on the same
data, then evaluate everything (and constant velocity) on every test set. Every step is skipped when its
output is already complete, so an interrupted run continues where it stopped.
"""

from __future__ import annotations

import dataclasses
import json
import pathlib
from typing import Literal

import tyro

from fdm_jax.data.collect import CollectArgs, collect_main
from fdm_jax.eval.report import EvalArgs, eval_main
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


SCALES = {
    # A few thousand windows: small batches give enough optimiser steps in a few minutes per model.
    "demo": Scale(train_envs=256, train_seconds=30.0, rounds=0, test_envs=64, test_seconds=20.0, epochs=12,
                  batch_size=128),
    # docs/reference.md: 15 rounds of 80k windows (10k envs), 8 epochs per round; 50k test windows per world.
    "paper": Scale(train_envs=10_000, train_seconds=20.0, rounds=15, test_envs=6_000, test_seconds=20.0, epochs=8,
                   batch_size=2048),
}


@dataclasses.dataclass(frozen=True)
class ComparisonArgs:
    out: pathlib.Path = pathlib.Path("out")
    scale: Literal["demo", "paper"] = "demo"
    platform: str = "quadruped"
    backend: Literal["auto", "mjx", "mujoco"] = "auto"
    seed: int = 0
    ablations: bool = True
    """Also train and evaluate the three input ablations."""


def _complete(path: pathlib.Path, marker: str) -> bool:
    return (path / marker).exists()


def collect(args: ComparisonArgs, world: str, out: pathlib.Path, envs: int, seconds: float, seed: int) -> None:
    if _complete(out, "metadata.json"):
        return
    collect_main(CollectArgs(platform=args.platform, world=world, out=out, envs=envs, seconds=seconds,
                             backend=args.backend, seed=seed, preset=args.scale, resume=out.exists()))


def train(args: ComparisonArgs, scale: Scale, out: pathlib.Path, train_data: tuple[pathlib.Path, ...],
          model: str, ablation: str = "none") -> None:
    if _complete(out, "metrics.json"):
        return
    batch_size = scale.batch_size if model == "fdm" else None  # Kim et al. keep their own batch size
    train_main(TrainArgs(out=out, data=train_data, model=model, ablation=ablation, preset=args.scale,
                         epochs=scale.epochs, batch_size=batch_size, seed=args.seed, resume=out.exists()))


def train_data(args: ComparisonArgs, scale: Scale) -> tuple[pathlib.Path, ...]:
    """One collection at demo scale; at paper scale our FDM trains in collect-then-train rounds and the
    other models train on the union of those rounds' data."""
    if not scale.rounds:
        out = args.out / "data" / "train"
        collect(args, "train", out, scale.train_envs, scale.train_seconds, args.seed)
        return (out,)
    run = args.out / "runs" / "fdm"
    if not _complete(run, "metrics.json"):
        train_main(TrainArgs(out=run, rounds=scale.rounds, platform=args.platform, envs=scale.train_envs,
                             seconds=scale.train_seconds, backend=args.backend, preset=args.scale,
                             epochs=scale.epochs, seed=args.seed, resume=run.exists()))
    return tuple(sorted((run / "rounds").glob("round_*")))


def run_comparison(args: ComparisonArgs) -> dict:
    scale = SCALES[args.scale]
    data, runs = args.out / "data", args.out / "runs"
    training = train_data(args, scale)
    tests = []
    for i, world in enumerate(TEST_WORLDS):
        tests.append(data / f"test_{world}")
        collect(args, world, tests[-1], scale.test_envs, scale.test_seconds, args.seed + TEST_SEED_OFFSET + i)
    trained = [("fdm", "none"), ("kim", "none")] + ([("fdm", a) for a in ABLATIONS] if args.ablations else [])
    run_dirs = []
    for model, ablation in trained:
        run_dirs.append(runs / (model if ablation == "none" else ablation))
        train(args, scale, run_dirs[-1], training, model, ablation)
    return eval_main(EvalArgs(run=tuple(run_dirs), test=tuple(tests), out=args.out / "report"))


if __name__ == "__main__":
    metrics = run_comparison(tyro.cli(ComparisonArgs))
    print(json.dumps({w: {m: round(v["final_error_mean"], 3) for m, v in ms.items()}
                      for w, ms in metrics["worlds"].items()}, indent=1))
