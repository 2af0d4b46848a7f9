"""Where constant velocity's error on flat ground comes from: the gait's envelope and lag, or its tracking.

    python experiments/tracking.py --seed 1000 --envs 64 --seconds 60

Collects plane windows the way collection does (training command sampler, respawn), then predicts each
non-failing window's 5 s displacement three ways and reports the final-step error of each:
- `commanded`: constant velocity on the commands given (the baseline of the paper's tables);
- `gait_command`: constant velocity on the command the gait actually pursues (the commands passed through
  its envelope and acceleration limit, `fdm_jax.robots.trot`), averaged over each 0.5 s step: what is left
  of the error once envelope and lag are known is the gait's own velocity tracking;
- `achieved_velocity`: the robot's measured base velocity, averaged over each step and integrated the
  same way: the integration's own error (the velocity varies within a step).
The split between `commanded` and `gait_command` is the lag and envelope; between `gait_command` and the
truth, steady tracking error and drift (yaw error shown separately).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import tyro

from fdm_jax import configure_runtime
from fdm_jax.data import windows as W
from fdm_jax.data.commands import random_command_rollout
from fdm_jax.eval.locomotion import final_errors, plane_windows
from fdm_jax.geometry import integrate_velocities
from fdm_jax.io import emit_json
from fdm_jax.models.integrate import PREDICTION_DT_S
from fdm_jax.robots import get_platform
from fdm_jax.robots.trot import TrotConfig, pursued_command
from fdm_jax.sim.rollout import COMMAND_HOLD_TICKS, Simulator
from fdm_jax.terrain import build_world


@dataclasses.dataclass(frozen=True)
class TrackingArgs:
    seed: int = 1000
    """Seeds the plane world, spawns and commands (1000: the demo's plane test set)."""
    envs: int = 64
    seconds: float = 60.0
    json: str | None = None
    """Also write the figures to this JSON file."""


def gait_commands(gait: TrotConfig, commands: np.ndarray) -> np.ndarray:
    """[N, T, 3] commands -> the [N, T, 3] commands the trot pursues (envelope + acceleration limit)."""
    def run(cmds):
        return jax.lax.scan(lambda prev, c: (pursued_command(gait, prev, c),) * 2, jnp.zeros(3), cmds)[1]
    return np.asarray(jax.jit(jax.vmap(run))(jnp.asarray(commands, jnp.float32)))


def step_means(per_tick: np.ndarray, env: np.ndarray, t0: np.ndarray, cfg: W.WindowConfig) -> np.ndarray:
    """[N, T, 3] per-tick twists -> [M, F, 3] their means over each window's prediction steps."""
    ticks = t0[:, None, None] + np.arange(cfg.horizon_ticks).reshape(cfg.future_len, cfg.future_stride)[None]
    return per_tick[env[:, None, None], ticks].mean(axis=2)


def tracking_report(args: TrackingArgs) -> dict:
    platform = get_platform("quadruped_scripted")
    world = build_world("plane", args.seed)
    sim = Simulator(platform, world, "mujoco")
    traj = random_command_rollout(platform, world, "mujoco", jax.random.key(args.seed), args.envs, args.seconds,
                                  simulator=sim)
    cfg = W.WindowConfig(dt=0.02, future_stride=COMMAND_HOLD_TICKS)
    windows, env, t0 = plane_windows(traj)
    truth = windows["future_pose"]
    predictions = {
        "commanded": windows["commands"],
        "gait_command": step_means(gait_commands(platform.robot.gait, traj["command"]), env, t0, cfg),
        "achieved_velocity": step_means(traj["base_vel"][..., [0, 1, 5]], env, t0, cfg),
    }
    result = {"windows": int(len(truth)), "failed_episodes": W.episode_counts(traj)["failed_episodes"],
              "seed": args.seed, "envs": args.envs, "seconds": args.seconds}
    for name, twists in predictions.items():
        final = final_errors(twists, truth)
        pose = np.asarray(integrate_velocities(jnp.asarray(twists), PREDICTION_DT_S))
        yaw = np.abs(np.angle(np.exp(1j * (np.arctan2(pose[:, -1, 2], pose[:, -1, 3])
                                          - np.arctan2(truth[:, -1, 2], truth[:, -1, 3])))))
        result[name] = {"final_error_mean_m": round(float(final.mean()), 3),
                        "final_error_median_m": round(float(np.median(final)), 3),
                        "final_yaw_error_mean_rad": round(float(yaw.mean()), 3)}
    return result


def main(args: TrackingArgs) -> dict:
    result = tracking_report(args)
    emit_json(result, args.json)
    return result


if __name__ == "__main__":
    configure_runtime()
    main(tyro.cli(TrackingArgs))
