"""Score a training policy's latest published checkpoint on the tuning seeds, never the page's.

    python experiments/policy_tuning.py RUN [--log TUNING.jsonl]

copies RUN/policy.{json,msgpack} (what `train-policy` publishes after every chunk) to
RUN/snapshots/<steps>/, so that the checkpoint scored stays loadable after the run moves on, and appends one
line to the log (default RUN/tuning.jsonl): 0.15 and 0.20 m stair flights crossed of 10 at seeds 0, 1 and 2,
falls and constant velocity's 5 s error on one plane (32 robots x 30 s, seed 0). The locomotion page
(`experiments/locomotion.py`) reports at seeds 7000-7002; the checkpoint it shows is the one chosen here.
"""

from __future__ import annotations

import dataclasses
import json
import pathlib
import shutil
import time

import tyro

from fdm_jax import configure_runtime
from fdm_jax.eval.locomotion import LocomotionEvalConfig, crossings, flat_ground, stairs_course
from fdm_jax.robots.platforms import learned_platform
from fdm_jax.robots.policy import META_FILE, POLICY_FILE

TUNING_SEEDS = (0, 1, 2)
RISES = (0.15, 0.20)


@dataclasses.dataclass(frozen=True)
class PolicyTuningArgs:
    run: tyro.conf.Positional[pathlib.Path]
    """A `train-policy` run directory."""
    log: pathlib.Path | None = None
    """Where the line is appended (default RUN/tuning.jsonl)."""


def snapshot(run: pathlib.Path) -> pathlib.Path:
    """RUN/snapshots/<steps>: a copy of the run's published policy (kept if it is there)."""
    meta = json.loads((run / META_FILE).read_text())
    snap = run / "snapshots" / f"{meta['total_steps']:012d}"
    if not snap.exists():
        partial = snap.with_name(snap.name + ".partial")
        shutil.rmtree(partial, ignore_errors=True)
        partial.mkdir(parents=True)
        for name in (META_FILE, POLICY_FILE):
            shutil.copy(run / name, partial / name)
        partial.rename(snap)
    return snap


def score(policy_dir: pathlib.Path) -> dict:
    platform = learned_platform("quadruped", policy_dir)
    started = time.time()
    line = {"steps": json.loads((policy_dir / META_FILE).read_text())["total_steps"], "policy": str(policy_dir)}
    for rise in RISES:
        world, far_end = stairs_course(rise)
        line[f"stairs_{rise:.2f}"] = [crossings(platform, world, far_end, seed=seed) for seed in TUNING_SEEDS]
    flat = flat_ground(platform, TUNING_SEEDS[0], LocomotionEvalConfig(flat_envs=32, flat_seconds=30.0))
    line.update(flat_falls=flat["falls"], const_vel_final_error_m=round(flat["const_vel_final_error_m"], 3),
                seconds=round(time.time() - started))
    return line


def main(args: PolicyTuningArgs) -> dict:
    line = score(snapshot(args.run))
    log = args.log or args.run / "tuning.jsonl"
    with open(log, "a") as f:
        f.write(json.dumps(line) + "\n")
    print(json.dumps(line))
    return line


if __name__ == "__main__":
    configure_runtime()
    main(tyro.cli(PolicyTuningArgs))
