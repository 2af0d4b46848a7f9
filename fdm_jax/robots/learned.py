"""The learned quadruped: a policy's residual over the trot's joint targets, as a platform controller.

ctrl = trot(command) + action_scale * clip(policy(observation), -1, 1) (`residual_ctrl`). The observation is
`policy_observation`, the one function the training env (`fdm_jax.locomotion.env`) and this controller
both call, so what a policy was trained on is what it sees when it drives collection or navigation.
Observation [observation_size(cfg)]: command 3, projected gravity 3, base linear and angular velocity 6
(base frame), joint positions minus the standing pose 12, joint velocities 12, last action 12, gait phase
(sin, cos) 2, the heading error (sin, cos of the reference heading minus the base's yaw) 2, and for a
perceptive policy its height scan (legged_gym's 17 x 11 points at 0.1 m around the base), terrain z minus
base z. The reference heading is the episode's first yaw turned by every yaw rate commanded since
(`next_reference_yaw`): the training env rewards velocity tracking in it, so that walking on along a step
after turning away from it does not pay, and the controller keeps it as the env does.
"""

from __future__ import annotations

import dataclasses
import functools
import pathlib

import jax.numpy as jnp
from flax import struct

from fdm_jax.configs import config_from_dict
from fdm_jax.robots import sensors, trot
from fdm_jax.robots.policy import META_FILE, load_policy
from fdm_jax.terrain.grid import HeightGrid

POLICY_SCAN = sensors.HeightScanConfig(x_range=(-0.8, 0.8), y_range=(-0.5, 0.5), offset=0.0)


@dataclasses.dataclass(frozen=True)
class ResidualConfig:
    """What a policy and its controller share. action_scale: rad of joint target per unit action (legged_gym's
    0.25: a residual must be able to lift a foot over a riser the trot would stub)."""

    action_scale: float = 0.25
    perceptive: bool = True
    scan: sensors.HeightScanConfig = POLICY_SCAN


def observation_size(cfg: ResidualConfig, n_joints: int = 12) -> int:
    rows, cols = cfg.scan.shape
    return 12 + 3 * n_joints + 4 + (rows * cols if cfg.perceptive else 0)


def standing_joints(robot) -> jnp.ndarray:
    """[12] the joint angles of the standing pose, the zero of the observed joint positions."""
    return robot.initial_qpos(jnp.zeros(2), jnp.zeros(()), jnp.zeros(()))[7:]


def next_reference_yaw(ref_yaw, command, dt: float):
    """The reference heading [] (rad) one tick of `dt` s later, under `command` [3] (its yaw rate)."""
    return ref_yaw + command[2] * dt


def policy_observation(robot, cfg: ResidualConfig, qpos, qvel, command, last_action, phase, ref_yaw,
                       grid: HeightGrid) -> jnp.ndarray:
    """One env: qpos [19], qvel [18], command [3], last_action [12], phase [] (the trot's, in [0, 1)),
    ref_yaw [] (the reference heading, rad) -> [observation_size(cfg)] (module docstring)."""
    base = sensors.base_kinematics(qpos, qvel)
    heading_error = ref_yaw - base.yaw
    parts = [command, base.projected_gravity, base.lin_vel_base, base.ang_vel_base,
             robot.joint_positions(qpos) - standing_joints(robot), robot.joint_velocities(qvel), last_action,
             jnp.sin(2 * jnp.pi * phase)[None], jnp.cos(2 * jnp.pi * phase)[None],
             jnp.sin(heading_error)[None], jnp.cos(heading_error)[None]]
    if cfg.perceptive:
        parts.append(sensors.height_scan(grid, base.pos_world, base.yaw, cfg.scan).ravel())
    return jnp.concatenate(parts)


def clip_action(action: jnp.ndarray) -> jnp.ndarray:
    """The action [..., 12] a policy's Gaussian output becomes, in [-1, 1]: what the env steps, observes as the
    last action and penalises, and what the controller runs."""
    return jnp.clip(action, -1.0, 1.0)


def residual_ctrl(cfg: ResidualConfig, trot_ctrl: jnp.ndarray, action: jnp.ndarray) -> jnp.ndarray:
    """Joint targets [..., 12]: the trot's plus the scaled residual of a clipped `action`."""
    return trot_ctrl + cfg.action_scale * action


@struct.dataclass
class LearnedState:
    """trot: the gait's state; action: [12] the policy's last action; ref_yaw: [] the reference heading."""

    trot: trot.TrotState
    action: jnp.ndarray
    ref_yaw: jnp.ndarray


def residual_config_of(meta: dict) -> ResidualConfig:
    """The ResidualConfig a policy.json records (its training env's)."""
    return config_from_dict(ResidualConfig, meta["train_config"]["env"]["residual"])


@functools.lru_cache(maxsize=None)
def _policy(policy_dir: str):
    """(act, ResidualConfig) of a policy directory, loaded once per process."""
    act, meta = load_policy(pathlib.Path(policy_dir))
    return act, residual_config_of(meta)


def check_policy_dir(policy_dir: pathlib.Path) -> None:
    """Refuses a directory without a policy when the platform is built, not when its controller first runs."""
    if not (policy_dir / META_FILE).exists():
        raise FileNotFoundError(f"{policy_dir / META_FILE} does not exist: a learned platform needs a policy "
                                "trained by `python -m fdm_jax train-policy --out DIR`")


def learned_init(robot, qpos) -> LearnedState:
    return LearnedState(trot.trot_init(robot.gait, robot.geometry, qpos), jnp.zeros(robot.n_joints),
                        sensors.base_kinematics(qpos, jnp.zeros(6)).yaw)


def learned_step(robot, policy_dir: str, state: LearnedState, qpos, qvel, command, grid: HeightGrid):
    """The controller tick of a learned quadruped (module docstring): (state, ctrl [12])."""
    act, cfg = _policy(policy_dir)
    obs = policy_observation(robot, cfg, qpos, qvel, command, state.action, state.trot.phase, state.ref_yaw, grid)
    trot_state, trot_ctrl = trot.trot_step(robot.gait, robot.geometry, state.trot, qpos, qvel, command, grid)
    action = clip_action(act(obs))
    ref_yaw = next_reference_yaw(state.ref_yaw, command, robot.gait.control_dt)
    return LearnedState(trot_state, action, ref_yaw), residual_ctrl(cfg, trot_ctrl, action)
