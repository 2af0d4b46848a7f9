"""Platform specs: which MJCF, which controller, and the arrays the env reads from a robot's state.

Every method is a pure JAX function of one env's arrays (jit- and vmap-able); the env vmaps them. A
``Platform`` is a frozen dataclass of hashable configs, so it can also be a static argument.
"""

from __future__ import annotations

import dataclasses
import pathlib

import jax.numpy as jnp

from fdm_jax.robots import learned, skid_steer, trot
from fdm_jax.geometry import yaw_quat
from fdm_jax.robots.kinematics import QuadrupedGeometry, legs_inverse
from fdm_jax.terrain.grid import HeightGrid

_HERE = pathlib.Path(__file__).parent


@dataclasses.dataclass(frozen=True)
class ServoConfig:
    """Joint servos of ``quadruped.xml`` (a test checks them against the MJCF)."""

    kp: float = 150.0
    kv: float = 4.0
    torque_limit: float = 80.0


@dataclasses.dataclass(frozen=True)
class Quadruped:
    """The 12-joint quadruped with its trot controller; qpos [19], qvel [18], ctrl [12] joint targets."""

    gait: trot.TrotConfig = dataclasses.field(default_factory=trot.perceptive_config)
    geometry: QuadrupedGeometry = dataclasses.field(default_factory=QuadrupedGeometry)
    servo: ServoConfig = dataclasses.field(default_factory=ServoConfig)
    mjcf: str = "quadruped.xml"
    n_joints: int = 12
    base_box_half: tuple[float, float, float] = (0.3, 0.12, 0.1)
    base_box_offset: tuple[float, float, float] = (0.0, 0.0, 0.0)

    @property
    def nominal_height(self) -> float:
        return self.gait.nominal_height

    def initial_qpos(self, xy, yaw, ground_z) -> jnp.ndarray:
        feet = self.geometry.nominal_feet_base.at[:, 2].set(-(self.nominal_height - self.geometry.foot_radius))
        base = jnp.stack([xy[0], xy[1], ground_z + self.nominal_height])
        return jnp.concatenate([base, yaw_quat(yaw), legs_inverse(self.geometry, feet)])

    def controller_init(self, qpos):
        return trot.trot_init(self.gait, self.geometry, qpos)

    def controller_step(self, ctrl_state, qpos, qvel, command, grid: HeightGrid):
        return trot.trot_step(self.gait, self.geometry, ctrl_state, qpos, qvel, command, grid)

    def joint_torque(self, ctrl, qpos, qvel) -> jnp.ndarray:
        """[12] torque (N m) the position servos apply for targets ``ctrl``."""
        torque = self.servo.kp * (ctrl - qpos[7:19]) - self.servo.kv * qvel[6:18]
        return jnp.clip(torque, -self.servo.torque_limit, self.servo.torque_limit)

    def joint_positions(self, qpos) -> jnp.ndarray:
        return qpos[7:19]

    def joint_velocities(self, qvel) -> jnp.ndarray:
        return qvel[6:18]


@dataclasses.dataclass(frozen=True)
class LearnedQuadruped(Quadruped):
    """The quadruped driven by a trained policy's residual over its trot (`fdm_jax.robots.learned`).

    policy_dir: the directory `train-policy` wrote (policy.msgpack + policy.json), kept as a string so the
    platform stays hashable; its parameters are loaded once per process. The controller state is a
    `learned.LearnedState`."""

    policy_dir: str = ""

    def controller_init(self, qpos):
        return learned.learned_init(self, qpos)

    def controller_step(self, ctrl_state, qpos, qvel, command, grid: HeightGrid):
        return learned.learned_step(self, self.policy_dir, ctrl_state, qpos, qvel, command, grid)


@dataclasses.dataclass(frozen=True)
class Wheeled:
    """The skid-steer robot; qpos [11], qvel [10], ctrl [4] wheel speed targets (rad/s)."""

    drive: skid_steer.SkidSteerConfig = dataclasses.field(default_factory=skid_steer.SkidSteerConfig)
    mjcf: str = "wheeled.xml"
    n_joints: int = 4
    base_box_half: tuple[float, float, float] = (0.3, 0.2, 0.08)
    base_box_offset: tuple[float, float, float] = (0.0, 0.0, 0.0)

    @property
    def nominal_height(self) -> float:
        return self.drive.nominal_height

    def initial_qpos(self, xy, yaw, ground_z) -> jnp.ndarray:
        return skid_steer.wheeled_initial_qpos(self.drive, xy, yaw, ground_z)

    def controller_init(self, qpos):
        return skid_steer.skid_steer_init()

    def controller_step(self, ctrl_state, qpos, qvel, command, grid: HeightGrid):
        return skid_steer.skid_steer_step(self.drive, ctrl_state, qpos, qvel, command)

    def joint_torque(self, ctrl, qpos, qvel) -> jnp.ndarray:
        """[4] wheel torque (N m) the velocity servos apply for speed targets ``ctrl``."""
        torque = self.drive.kv * (ctrl - qvel[6:10])
        return jnp.clip(torque, -self.drive.torque_limit, self.drive.torque_limit)

    def joint_positions(self, qpos) -> jnp.ndarray:
        """[4] wheel angles wrapped to (-pi, pi]: a wheel's absolute angle carries no information."""
        return jnp.angle(jnp.exp(1j * qpos[7:11]))

    def joint_velocities(self, qvel) -> jnp.ndarray:
        return qvel[6:10]


@dataclasses.dataclass(frozen=True)
class Platform:
    """A named robot: its MJCF (robot only; ``scene.build_model`` adds the terrain) and its controller.

    Root body ``base`` with a free joint first: qpos[0:3] position (world), qpos[3:7] quaternion (w, x, y, z),
    qpos[7:] joints; qvel[0:3] linear velocity (world), qvel[3:6] angular velocity (base frame).
    """

    name: str
    robot: Quadruped | LearnedQuadruped | Wheeled

    @property
    def mjcf_path(self) -> pathlib.Path:
        return _HERE / self.robot.mjcf

    @property
    def n_joints(self) -> int:
        return self.robot.n_joints

    @property
    def base_box_half(self) -> tuple[float, float, float]:
        return self.robot.base_box_half

    @property
    def base_box_offset(self) -> tuple[float, float, float]:
        return self.robot.base_box_offset

    @property
    def nominal_height(self) -> float:
        """Base height (m) over flat ground when standing."""
        return self.robot.nominal_height

    def initial_qpos(self, xy, yaw, ground_z) -> jnp.ndarray:
        """[nq] standing pose at world ``xy`` [2] with heading ``yaw`` on ground at height ``ground_z``."""
        return self.robot.initial_qpos(xy, yaw, ground_z)

    def controller_init(self, qpos):
        """Controller state (pytree) for a robot standing at ``qpos``."""
        return self.robot.controller_init(qpos)

    def controller_step(self, ctrl_state, qpos, qvel, command, grid: HeightGrid):
        """(state, qpos, qvel, command [3] = (vx, vy, yaw rate) heading frame, grid) -> (state, ctrl [nu]);
        ``ctrl`` is held for the next 0.02 s (four physics steps)."""
        return self.robot.controller_step(ctrl_state, qpos, qvel, command, grid)

    def joint_torque(self, ctrl, qpos, qvel) -> jnp.ndarray:
        """[n_joints] torque (N m) the actuators apply: the energy label."""
        return self.robot.joint_torque(ctrl, qpos, qvel)

    def joint_positions(self, qpos) -> jnp.ndarray:
        """[n_joints] the joint positions that go into proprioception."""
        return self.robot.joint_positions(qpos)

    def joint_velocities(self, qvel) -> jnp.ndarray:
        """[n_joints] the joint velocities that go into proprioception."""
        return self.robot.joint_velocities(qvel)


# The committed policies of the learned platforms, one directory (policy.msgpack + policy.json) per platform.
POLICIES = _HERE / "policies"
PLATFORM_NAMES: tuple[str, ...] = ("quadruped", "quadruped_scripted", "quadruped_quiet", "wheeled")
# How each platform moves, in words (results pages name it beside the platform).
PLATFORM_GAITS = {"quadruped": "a perceptive policy learned with brax PPO as a residual over the trot",
                  "quadruped_scripted": "the scripted trot", "quadruped_quiet": "the scripted blind, low-clearance trot",
                  "wheeled": "skid steer"}
# The trot of each quadruped platform: what the scripted ones walk with and what a learned one's policy corrects.
_TROTS = {"quadruped": trot.perceptive_config, "quadruped_scripted": trot.perceptive_config,
          "quadruped_quiet": trot.blind_config}


def get_platform(name: str) -> Platform:
    """The platform called ``name`` (one of ``PLATFORM_NAMES``): ``quadruped`` walks with its committed learned
    policy (``POLICIES / "quadruped"``); ``quadruped_scripted`` is the same body with the trot alone;
    ``quadruped_quiet`` the blind, low-clearance trot; ``wheeled`` the skid-steer robot."""
    if name == "quadruped":
        return learned_platform(name, POLICIES / name)
    if name == "wheeled":
        return Platform(name, Wheeled())
    if name in _TROTS:
        return scripted_platform(name)
    raise ValueError(f"unknown platform {name!r}: choose one of {', '.join(PLATFORM_NAMES)}")


def scripted_platform(name: str) -> Platform:
    """Quadruped platform ``name``'s body walking with its trot alone: the platform itself where it is scripted,
    the body a policy is trained on where it is learned."""
    if name not in _TROTS:
        raise ValueError(f"platform {name!r} has no trot: the quadrupeds are {', '.join(_TROTS)}")
    return Platform(name, Quadruped(gait=_TROTS[name]()))


def learned_platform(name: str, policy_dir: str | pathlib.Path) -> Platform:
    """Quadruped platform ``name``'s body and trot driven by the policy in ``policy_dir``."""
    if name not in _TROTS:
        raise ValueError(f"platform {name!r} has no trot for a policy to correct: learned platforms are "
                         f"quadrupeds ({', '.join(_TROTS)})")
    learned.check_policy_dir(pathlib.Path(policy_dir))
    return Platform(name, LearnedQuadruped(gait=_TROTS[name](), policy_dir=str(pathlib.Path(policy_dir).resolve())))
