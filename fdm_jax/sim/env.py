"""The environment: one control tick = controller at 50 Hz + 4 physics steps at 200 Hz.

The tick is split at the physics call so that both backends share everything else:

    control(state, qpos, qvel, command) -> (state, ctrl)          pure JAX, one env (callers vmap)
    physics: ctrl -> (qpos, qvel) after 4 steps                     MJX (jit) or MuJoCo C (host)
    observe(before, after, qpos, qvel, ctrl, command) -> state      pure JAX: sensors, labels, freezing

After an env's first failure (or once it has left the world) its state is frozen: the record it reports
stays exactly the one of that tick, so labels never change afterwards.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from flax import struct

from fdm_jax.robots import Platform
from fdm_jax.sim import failure as failure_lib
from fdm_jax.robots import sensors
from fdm_jax.terrain.grid import HeightGrid, height_at

CONTROL_DT = 0.02
PHYSICS_STEPS_PER_TICK = 4
# Base travel in one tick beyond which the physics has blown up: 0.5 m in 20 ms is 25 m/s. MuJoCo C resets
# a diverged simulation to the model's default pose, which shows as such a jump; MJX gives NaN instead.
MAX_TICK_TRAVEL_M = 0.5


@dataclasses.dataclass(frozen=True)
class EnvConfig:
    """failure: thresholds of the failure labels. edge_margin: m; an env ends (without a failure label)
    when its base comes closer than this to the world's edge, long before a foot could leave it."""

    failure: failure_lib.FailureConfig = failure_lib.FailureConfig()
    energy: sensors.EnergyConfig = sensors.EnergyConfig()
    edge_margin: float = 1.5


def colliders_reach_past_base(model: mujoco.MjModel, body: str = "base") -> bool:
    """Whether a collider off the base (a wheel, a foot, a shank) reaches past the base box ahead or behind
    in the model's default pose, by its bounding box along the base's x axis: such a platform can be
    pressed against a wall without base contact."""
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    base = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, body)
    rot = data.xmat[base].reshape(3, 3)
    box_front = max(model.geom_size[g, 0] + abs(model.geom_pos[g, 0]) for g in range(model.ngeom)
                    if model.geom_bodyid[g] == base and model.geom_type[g] == mujoco.mjtGeom.mjGEOM_BOX)

    def reach(g: int) -> float:
        geom_rot = data.geom_xmat[g].reshape(3, 3)
        centre = rot.T @ (data.geom_xpos[g] + geom_rot @ model.geom_aabb[g, :3] - data.xpos[base])
        return abs(centre[0]) + (np.abs(rot.T @ geom_rot) @ model.geom_aabb[g, 3:])[0]

    reaches = [reach(g) for g in range(model.ngeom) if model.geom_bodyid[g] not in (0, base) and model.geom_contype[g]]
    return bool(reaches) and max(reaches) > box_front


def default_config(model: mujoco.MjModel) -> EnvConfig:
    """Stalls count as failures exactly for platforms whose colliders reach past the base box."""
    failure = dataclasses.replace(EnvConfig.failure, stall_enabled=colliders_reach_past_base(model))
    return EnvConfig(failure=failure)


@struct.dataclass
class Terrain:
    """What the env reads of the world at every tick: the height grid and the base's colliders."""

    grid: HeightGrid
    colliders: failure_lib.BoxColliders


@struct.dataclass
class TickRecord:
    """What one env reports at one tick (the state at time tick * CONTROL_DT).

    pos_world [3] m; yaw [] rad; proprio [P] (its command part is the one of the tick just run);
    collision [] base-terrain contact now; failed [] true since the first failure; valid [] false once the
    env ended without failure (it left the world, or its physics blew up); unstable [] true if it ended
    because its physics blew up (a NaN state, or a jump of more than MAX_TICK_TRAVEL_M); energy []
    sum(torque^2) * 1e-3; base_vel [6] linear (m/s) and angular (rad/s) velocity in the base frame.
    Commands are inputs, not observations: the runner records them.
    """

    pos_world: jnp.ndarray
    yaw: jnp.ndarray
    proprio: jnp.ndarray
    collision: jnp.ndarray
    failed: jnp.ndarray
    valid: jnp.ndarray
    unstable: jnp.ndarray
    energy: jnp.ndarray
    base_vel: jnp.ndarray


@struct.dataclass
class EnvState:
    """One env's state besides its physics; `record` is its (frozen-after-failure) report."""

    controller: object
    last_action: jnp.ndarray  # [nu], applied during the last tick
    prev_action: jnp.ndarray  # [nu], the one before
    failure: failure_lib.FailureState
    record: TickRecord

    @property
    def frozen(self) -> jnp.ndarray:
        return frozen(self.record.failed, self.record.valid)


def frozen(failed, valid):
    """Envs (or ticks) whose state no longer changes: failed, or ended by leaving the world. Works on
    numpy and jax bool arrays alike (records on the host, state in a jitted tick)."""
    return failed | ~valid


def inside_world(grid: HeightGrid, xy: jnp.ndarray, margin: float) -> jnp.ndarray:
    return jnp.all((xy >= grid.origin + margin) & (xy <= grid.extent - margin))


def _sense(platform: Platform, terrain: Terrain, cfg: EnvConfig, qpos, qvel, command, last_action,
           prev_action, failure: failure_lib.FailureState, was_valid, previous_pos=None):
    """Sensors and labels of one env at one tick. previous_pos [3]: the base position a tick earlier (None:
    the first tick). Returns (record, failure state)."""
    base = sensors.base_kinematics(qpos, qvel)
    previous_pos = base.pos_world if previous_pos is None else previous_pos
    unstable = ~(jnp.all(jnp.isfinite(qpos)) & jnp.all(jnp.isfinite(qvel))
                 & (jnp.linalg.norm(base.pos_world - previous_pos) < MAX_TICK_TRAVEL_M))
    proprio = sensors.proprioception(base, platform.joint_positions(qpos), platform.joint_velocities(qvel),
                                     command, last_action, prev_action)
    failure, flags = failure_lib.failure_step(failure, terrain.grid, base, command, terrain.colliders,
                                              CONTROL_DT, cfg.failure)
    torque = platform.joint_torque(last_action, qpos, qvel)
    record = TickRecord(
        pos_world=base.pos_world,
        yaw=base.yaw,
        proprio=proprio,
        collision=flags.contact,
        # A diverged step says nothing of the terrain: MuJoCo C resets the env to the model's default pose,
        # wherever that lies, so its labels there would be of a teleported robot.
        failed=failure.failed & ~unstable,
        valid=was_valid & inside_world(terrain.grid, base.pos_world[:2], cfg.edge_margin) & ~unstable,
        unstable=unstable,
        energy=sensors.energy(torque, cfg.energy),
        base_vel=jnp.concatenate([base.lin_vel_base, base.ang_vel_base]),
    )
    return record, failure


def spawn_qpos(platform: Platform, grid: HeightGrid, xy: jnp.ndarray, yaw: jnp.ndarray) -> jnp.ndarray:
    """Standing pose at a spawn point: xy [2] world m, yaw [] rad. Returns qpos [nq]."""
    return platform.initial_qpos(xy, yaw, height_at(grid, xy))


def reset(platform: Platform, terrain: Terrain, cfg: EnvConfig, qpos, qvel) -> EnvState:
    """Env state for physics at (qpos [nq], qvel [nv]) under a zero command."""
    # Actions before the first tick are unknown; zeros reach only the first two history records.
    no_action = jnp.zeros(platform.n_joints)
    record, failure = _sense(platform, terrain, cfg, qpos, qvel, jnp.zeros(3), no_action, no_action,
                             failure_lib.FailureState.initial(), jnp.ones((), bool))
    return EnvState(platform.controller_init(qpos), no_action, no_action, failure, record)


def control(platform: Platform, terrain: Terrain, state: EnvState, qpos, qvel, command):
    """Controller half of a tick. command [3] (vx, vy, yaw rate) in the base frame.

    Returns (state with the new controller state, ctrl [nu] to hold for the tick).
    """
    controller, ctrl = platform.controller_step(state.controller, qpos, qvel, command, terrain.grid)
    return state.replace(controller=controller), ctrl


def observe(platform: Platform, terrain: Terrain, cfg: EnvConfig, before: EnvState, after: EnvState,
            qpos, qvel, ctrl, command) -> EnvState:
    """Sensor half of a tick at the new physics state (qpos, qvel), then freezing.

    before: the state at the start of the tick (what a frozen env keeps); after: what `control` returned;
    ctrl, command: what the tick applied.
    """
    record, failure = _sense(platform, terrain, cfg, qpos, qvel, command, ctrl,
                             before.last_action, before.failure, before.record.valid, before.record.pos_world)
    stepped = after.replace(last_action=ctrl, prev_action=before.last_action, failure=failure,
                            record=record)
    return jax.tree.map(lambda old, new: jnp.where(before.frozen, old, new), before, stepped)
