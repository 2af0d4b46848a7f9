"""Reality families: physics and sensing the training simulator does not have, for a "real" dataset.

A reality is a name; several compose (applied in the order given). Physics families edit the compiled
MuJoCo model (`apply_physics`), sensing families perturb what a window records (`perturb_windows`):

- ``ice``: sliding friction 0.25 on every geom (ours: 1.0);
- ``soft``: compliant ground: the terrain's contact time constant 0.1 s and impedance 0.5-0.9 (MuJoCo's
  default 0.02 s, 0.9-0.95), so feet sink in;
- ``grass``: velocity-dependent drag on every body (MuJoCo's viscous fluid model, viscosity 3 Pa s), as
  tall grass or entanglement slows the legs;
- ``weak_motors``: the joint servos' stiffness, damping and torque limit at 0.6 of the platform's;
- ``proprio_noise``: Gaussian noise on the recorded proprioception (legged_gym's noise scales: gravity
  0.05, linear velocity 0.1 m/s, angular velocity 0.2 rad/s, joint positions 0.01 rad, joint velocities
  1.5 rad/s; commands and actions exact);
- ``map_bias``: the height scan read from a map 5 cm too high (an elevation map's bias).
Actuation delay is not modelled: it would change the controller, not the world.
"""

from __future__ import annotations

import copy

import mujoco
import numpy as np

from fdm_jax.sim.scene import TERRAIN_GEOM
from fdm_jax.terrain.grid import World

PHYSICS_REALITIES = ("ice", "soft", "grass", "weak_motors")
SENSING_REALITIES = ("proprio_noise", "map_bias")
REALITY_NAMES = PHYSICS_REALITIES + SENSING_REALITIES

ICE_FRICTION = 0.25
SOFT_SOLREF = (0.1, 1.0)
SOFT_SOLIMP = (0.5, 0.9, 0.01, 0.5, 2.0)
GRASS_VISCOSITY = 3.0
WEAK_MOTOR_FACTOR = 0.6
MAP_BIAS_M = 0.05
# Per proprioception channel (sensors.proprioception's order, 12 joints): command 3, projected gravity 3,
# base linear velocity 3, base angular velocity 3, joint positions, joint velocities, last two actions.
_NOISE_BLOCKS = ((3, 0.0), (3, 0.05), (3, 0.1), (3, 0.2))


def check_realities(names: tuple[str, ...]) -> None:
    unknown = [n for n in names if n not in REALITY_NAMES]
    if unknown:
        raise ValueError(f"unknown reality {unknown[0]!r}: choose from {', '.join(REALITY_NAMES)}")
    if len(set(names)) != len(names):
        raise ValueError(f"reality {names}: each family at most once")


def apply_physics(model: mujoco.MjModel, names: tuple[str, ...]) -> mujoco.MjModel:
    """A copy of `model` with the physics families among `names` applied (the others are ignored); `model`
    itself where there are none."""
    check_realities(names)
    if not set(names) & set(PHYSICS_REALITIES):
        return model
    model = copy.deepcopy(model)
    terrain = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, TERRAIN_GEOM)
    for name in names:
        if name == "ice":
            model.geom_friction[:, 0] = ICE_FRICTION
        elif name == "soft":
            model.geom_solref[terrain] = SOFT_SOLREF
            model.geom_solimp[terrain] = SOFT_SOLIMP
        elif name == "grass":
            model.opt.viscosity = GRASS_VISCOSITY
        elif name == "weak_motors":
            model.actuator_gainprm[:, 0] *= WEAK_MOTOR_FACTOR
            model.actuator_biasprm[:, 1:3] *= WEAK_MOTOR_FACTOR
            model.actuator_forcerange *= WEAK_MOTOR_FACTOR
    return model


def proprio_noise_scale(proprio_dim: int) -> np.ndarray:
    """[proprio_dim] the noise std of each proprioception channel (module docstring)."""
    n_joints = (proprio_dim - 12) // 4
    scale = np.concatenate([np.full(n, s) for n, s in _NOISE_BLOCKS]
                           + [np.full(n_joints, 0.01), np.full(n_joints, 1.5), np.zeros(2 * n_joints)])
    return scale.astype(np.float32)


def sensed_world(world: World, names: tuple[str, ...]) -> World:
    """The world the height scan reads: `world` itself, or 5 cm higher under ``map_bias``."""
    if "map_bias" not in names:
        return world
    return World.from_heights(world.heights + MAP_BIAS_M, world.resolution, origin=world.origin)


def perturb_windows(windows: dict[str, np.ndarray], names: tuple[str, ...],
                    rng: np.random.Generator) -> dict[str, np.ndarray]:
    """`windows` with ``proprio_noise`` applied to history_proprio (the height scan's bias is applied when
    it is sensed, `sensed_world`)."""
    if "proprio_noise" not in names:
        return windows
    proprio = windows["history_proprio"]
    noise = rng.standard_normal(proprio.shape).astype(np.float32) * proprio_noise_scale(proprio.shape[-1])
    return {**windows, "history_proprio": proprio + noise}
