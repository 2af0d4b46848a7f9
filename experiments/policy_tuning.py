"""Score a training policy's chunk checkpoints on the tuning seeds, never the page's.

    python experiments/policy_tuning.py RUN [--log TUNING.jsonl]

    python experiments/policy_tuning.py RUN --publish fdm_jax/robots/policies/quadruped

appends one line to the log (default RUN/tuning.jsonl) for every checkpoint of the run
(RUN/chunks/NNN/, which `train-policy` writes after every chunk) that has none yet: 0.15 and 0.20 m stair
flights crossed of 10 at seeds 0, 1 and 2, falls, constant velocity's 5 s error and the joint effort on one
plane (32 robots x 30 s, seed 0). The chosen checkpoint (`choose`, by the rule of the run's platform) is the
one the locomotion page (`experiments/locomotion.py`) reports at seeds 7000-7002 and, with --publish, the one
copied (without its value network) to the directory a platform walks with.
"""

from __future__ import annotations

import dataclasses
import json
import pathlib
import time

import tyro

from fdm_jax import configure_runtime
from fdm_jax.eval.locomotion import LocomotionEvalConfig, crossings, flat_ground, stairs_course
from fdm_jax.locomotion.train import finished_chunks
from fdm_jax.robots.platforms import learned_platform
from fdm_jax.robots.policy import META_FILE, load_training_params, save_policy

TUNING_SEEDS = (0, 1, 2)
RISES = (0.15, 0.20)
# The learned-locomotion issue's goals as the tuning seeds measure them.
MAX_TRACKING_ERROR_M = 0.35
MIN_CROSSINGS_015 = 29


@dataclasses.dataclass(frozen=True)
class PolicyTuningArgs:
    run: tyro.conf.Positional[pathlib.Path]
    """A `train-policy` run directory."""
    log: pathlib.Path | None = None
    """Where the line is appended (default RUN/tuning.jsonl)."""
    publish: pathlib.Path | None = None
    """Copy the chosen checkpoint's policy (no value network) into this directory."""


def unscored(run: pathlib.Path, log: pathlib.Path) -> list[pathlib.Path]:
    """The run's finished chunk checkpoints (in chunk order) that `log` holds no line of; lines are matched
    by the checkpoint's steps, not its path, as a run directory may move."""
    scored = {json.loads(line)["steps"] for line in log.read_text().splitlines() if line.strip()} \
        if log.exists() else set()
    return [chunk for chunk in finished_chunks(run)
            if json.loads((chunk / "done.json").read_text())["total_steps"] not in scored]


def score(policy_dir: pathlib.Path) -> dict:
    """The tuning figures of the policy in `policy_dir` (its steps, platform and the directory's name with
    them)."""
    meta = json.loads((policy_dir / META_FILE).read_text())
    name = meta["train_config"]["env"]["platform"]
    platform = learned_platform(name, policy_dir)
    started = time.time()
    line = {"steps": meta["total_steps"], "platform": name, "policy": f"{policy_dir.parent.name}/{policy_dir.name}"}
    for rise in RISES:
        world, far_end = stairs_course(rise)
        line[f"stairs_{rise:.2f}"] = [crossings(platform, world, far_end, seed=seed) for seed in TUNING_SEEDS]
    flat = flat_ground(platform, TUNING_SEEDS[0], LocomotionEvalConfig(flat_envs=32, flat_seconds=30.0))
    line.update(flat_falls=flat["falls"], const_vel_final_error_m=round(flat["const_vel_final_error_m"], 3),
                energy_per_tick=round(flat["energy_per_tick"], 4), seconds=round(time.time() - started))
    return line


def _platform(line: dict) -> str:
    return line.get("platform", "quadruped")  # lines scored before they named it are the perceptive run's


def meets_goals(line: dict) -> bool:
    """Both platforms: no fall and tracking within MAX_TRACKING_ERROR_M; the perceptive one also crosses
    the 0.15 m flight MIN_CROSSINGS_015 of 30 times (the blind one is not asked to climb)."""
    walks = line["flat_falls"] == 0 and line["const_vel_final_error_m"] <= MAX_TRACKING_ERROR_M
    return walks and (_platform(line) != "quadruped" or sum(line["stairs_0.15"]) >= MIN_CROSSINGS_015)


def choose(lines: list[dict]) -> dict | None:
    """The checkpoint to report: among those meeting the goals on the tuning seeds (`meets_goals`), for the
    perceptive quadruped the one that crosses the 0.20 m flight most often, then the one that tracks best;
    for the quiet one the one with the least joint effort on the plane (what its torque penalty asks for),
    then the one that tracks best. None if none meets them."""
    eligible = [line for line in lines if meets_goals(line)]
    if eligible and _platform(eligible[0]) == "quadruped_quiet":
        return min(eligible, key=lambda line: (line["energy_per_tick"], line["const_vel_final_error_m"]))
    return min(eligible, key=lambda line: (-sum(line["stairs_0.20"]), line["const_vel_final_error_m"]),
               default=None)


def publish(checkpoint: pathlib.Path, out: pathlib.Path) -> None:
    """The checkpoint's normaliser and policy with its policy.json into `out`: what a platform loads."""
    normalizer, policy, _ = load_training_params(checkpoint)
    save_policy(out, normalizer, policy, json.loads((checkpoint / META_FILE).read_text()))


def main(args: PolicyTuningArgs) -> dict | None:
    """Scores the unscored checkpoints; returns the chosen line (published with --publish)."""
    log = args.log or args.run / "tuning.jsonl"
    for chunk in unscored(args.run, log):
        line = score(chunk)
        with open(log, "a") as f:
            f.write(json.dumps(line) + "\n")
        print(json.dumps(line), flush=True)
    chosen = choose([json.loads(line) for line in log.read_text().splitlines() if line.strip()])
    print(f"chosen: {json.dumps(chosen)}")
    if chosen is not None and args.publish is not None:
        publish(args.run / chosen["policy"], args.publish)
    return chosen


if __name__ == "__main__":
    configure_runtime()
    main(tyro.cli(PolicyTuningArgs))
