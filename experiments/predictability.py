"""How predictable is the robot at all: the error floor no model can beat for our platform and gait.

    python experiments/predictability.py --worlds plane 2d 3d 2d3d --envs 64 --seconds 30 [--run RUN] \\
        [--json FILE]

For each test world, two rollouts with the same world, spawns and command schedule; in the second every
robot starts with 1e-4 rad more yaw and 1e-3 m/s more forward velocity. The same windows are cut from
both (starts from 5 s on, eligible in both twins); per world the report gives the distance between the
twins' final (5 s) positions, where neither fails, and how often their failure labels disagree. A model
cannot predict better than the robot's own sensitivity to a perturbation this small, so the floor sits
beside constant velocity's error and, with --run, the trained model's error on the same windows.
"""

from __future__ import annotations

import dataclasses

import jax
import numpy as np
import tyro

from fdm_jax.data import windows as W
from fdm_jax.data.commands import CommandConfig, command_schedule
from fdm_jax.geometry import integrate_velocities
from fdm_jax.io import emit_json
from fdm_jax.models.integrate import PREDICTION_DT_S
from fdm_jax.sim.env import CONTROL_DT
from fdm_jax.sim.rollout import COMMAND_HOLD_TICKS, Simulator
from fdm_jax.terrain import build_world

# The demo's test sets use seed + 1000 + world index; the floor uses its own seeds.
SEED_OFFSET = 2_000
FIRST_START_S = 5.0


@dataclasses.dataclass(frozen=True)
class PredictabilityArgs:
    worlds: tuple[str, ...] = ("plane", "2d", "2d3d", "3d")
    envs: int = 64
    seconds: float = 30.0
    seed: int = 0
    platform: str = "quadruped"
    yaw_perturbation_rad: float = 1e-4
    velocity_perturbation_mps: float = 1e-3
    run: str | None = None
    """A trained run: its final error on the same (unperturbed) windows is reported beside the floor."""
    json: str | None = None


def perturbed(qpos: np.ndarray, qvel: np.ndarray, yaw: float, speed: float) -> tuple[np.ndarray, np.ndarray]:
    """Start states turned by `yaw` rad about z and pushed `speed` m/s along the base's heading."""
    q, v = qpos.copy(), qvel.copy()
    half = np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])
    w, x, y, z = q[:, 3], q[:, 4], q[:, 5], q[:, 6]
    hw, _, _, hz = half
    q[:, 3:7] = np.stack([hw * w - hz * z, hw * x - hz * y, hw * y + hz * x, hw * z + hz * w], axis=-1)
    heading = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    v[:, 0] += speed * np.cos(heading)
    v[:, 1] += speed * np.sin(heading)
    return q, v


def twin_windows(args: PredictabilityArgs, world_name: str, index: int):
    """(windows of the unperturbed twin, final xy of the perturbed one [M, 2], its failure labels [M])."""
    seed = args.seed + SEED_OFFSET + index
    world = build_world(world_name, seed)
    sim = Simulator(args.platform, world, "mujoco")
    n_ticks = int(round(args.seconds / CONTROL_DT))
    qpos, qvel = sim.spawn(seed, args.envs)
    schedule = command_schedule(jax.random.key(seed), args.envs, n_ticks, CommandConfig())
    command = lambda t: schedule[:, t // COMMAND_HOLD_TICKS]  # noqa: E731
    twins = [sim.run(qpos, qvel, command, n_ticks),
             sim.run(*perturbed(qpos, qvel, args.yaw_perturbation_rad, args.velocity_perturbation_mps), command,
                     n_ticks)]
    cfg = W.WindowConfig(dt=CONTROL_DT, future_stride=COMMAND_HOLD_TICKS)
    eligible = [W.eligible_starts(t["failed"], t["valid"], W.episodes_of(t), cfg) for t in twins]
    both = eligible[0] & eligible[1]
    both[:, : int(round(FIRST_START_S / CONTROL_DT))] = False
    env, t0 = np.nonzero(both)
    cut = [W.cut_windows(t, env, t0, cfg) for t in twins]
    sensed = W.sense_windows(world.grid(), twins[0]["pos_world"][env, t0], twins[0]["yaw"][env, t0])
    return {**cut[0], **sensed}, cut[1]


def floor_report(args: PredictabilityArgs) -> dict:
    horizon_s = W.WindowConfig().horizon_ticks * CONTROL_DT
    if args.seconds < FIRST_START_S + horizon_s + 1.0:
        raise ValueError(f"--seconds {args.seconds} leaves no window: windows start from {FIRST_START_S:g} s and "
                         f"look {horizon_s:g} s ahead; give at least {FIRST_START_S + horizon_s + 1.0:g}")
    model = None
    if args.run:
        from fdm_jax.models.runs import load_model
        model = load_model(args.run, platform=args.platform)
    report = {}
    for i, world in enumerate(args.worlds):
        a, b = twin_windows(args, world, i)
        fail_a, fail_b = a["future_failure"][:, -1], b["future_failure"][:, -1]
        neither = ~fail_a & ~fail_b
        truth = a["future_pose"][:, -1, :2]
        twin = np.linalg.norm(truth - b["future_pose"][:, -1, :2], axis=-1)[neither]
        const_vel = np.asarray(integrate_velocities(a["commands"], PREDICTION_DT_S))[:, -1, :2]
        row = {
            "windows": int(len(truth)), "windows_neither_fails": int(neither.sum()),
            "twin_distance_mean_m": float(twin.mean()), "twin_distance_median_m": float(np.median(twin)),
            "twin_distance_q90_m": float(np.quantile(twin, 0.9)),
            "failure_label_disagreement": float(np.mean(fail_a != fail_b)),
            "const_vel_error_mean_m": float(np.linalg.norm(const_vel - truth, axis=-1)[neither].mean()),
        }
        if model is not None:
            pose, _ = model.predict(a)
            row["model_error_mean_m"] = float(np.linalg.norm(pose[:, -1, :2] - truth, axis=-1)[neither].mean())
        report[world] = {k: (round(v, 4) if isinstance(v, float) else v) for k, v in row.items()}
    return {"envs": args.envs, "seconds": args.seconds, "seed": args.seed, "run": args.run, "worlds": report}


def main(args: PredictabilityArgs) -> dict:
    report = floor_report(args)
    emit_json(report, args.json)
    return report


if __name__ == "__main__":
    main(tyro.cli(PredictabilityArgs))
