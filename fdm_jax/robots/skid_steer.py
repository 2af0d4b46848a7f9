"""Skid-steer controller for the wheeled platform: a pure JAX function of (state, qpos, qvel, command).

The command's lateral part is ignored (the wheels cannot roll sideways); forward speed and yaw rate become
left and right wheel speeds. Skidding through a turn loses part of the commanded yaw rate, and a clipped
integral on the yaw-rate error wins most of it back.
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
from flax import struct

from fdm_jax.geometry import rotation_from_quat, yaw_quat

# Wheels in actuator order LF, RF, LH, RH: +1 on the left side, -1 on the right.
_WHEEL_SIDE = (1.0, -1.0, 1.0, -1.0)


@dataclasses.dataclass(frozen=True)
class SkidSteerConfig:
    """Geometry of ``wheeled.xml`` and controller gains (SI units).

    ``kv`` and ``torque_limit`` must equal the wheel servos' in the MJCF (a test checks it).
    """

    control_dt: float = 0.02
    wheel_radius: float = 0.12
    track_width: float = 0.54
    nominal_height: float = 0.17
    max_accel: tuple[float, float] = (1.0, 2.0)
    yaw_integral_gain: float = 1.0
    yaw_integral_limit: float = 0.5
    kv: float = 10.0
    torque_limit: float = 20.0


@struct.dataclass
class SkidSteerState:
    """command: [2] acceleration-limited (vx m/s, yaw rate rad/s); yaw_integral: [] rad/s."""

    command: jnp.ndarray
    yaw_integral: jnp.ndarray


def skid_steer_init() -> SkidSteerState:
    return SkidSteerState(command=jnp.zeros(2), yaw_integral=jnp.zeros(()))


def skid_steer_step(cfg: SkidSteerConfig, state: SkidSteerState, qpos: jnp.ndarray, qvel: jnp.ndarray,
                    command: jnp.ndarray) -> tuple[SkidSteerState, jnp.ndarray]:
    """(state, qpos [11], qvel [10], command [3] heading frame) -> (state, wheel speed targets [4] rad/s)."""
    wanted = command[jnp.array([0, 2])]
    step = jnp.array(cfg.max_accel) * cfg.control_dt
    cmd = state.command + jnp.clip(wanted - state.command, -step, step)
    yaw_rate = (rotation_from_quat(qpos[3:7]) @ qvel[3:6])[2]
    integral = jnp.clip(state.yaw_integral + cfg.yaw_integral_gain * (cmd[1] - yaw_rate) * cfg.control_dt,
                        -cfg.yaw_integral_limit, cfg.yaw_integral_limit)
    side_speed = cmd[0] - jnp.array(_WHEEL_SIDE) * (cmd[1] + integral) * cfg.track_width / 2
    return SkidSteerState(command=cmd, yaw_integral=integral), side_speed / cfg.wheel_radius


def wheeled_initial_qpos(cfg: SkidSteerConfig, xy, yaw, ground_z) -> jnp.ndarray:
    """[11] resting pose: base at ``nominal_height`` over ``ground_z``, wheels at zero angle."""
    base = jnp.array([xy[0], xy[1], ground_z + cfg.nominal_height])
    return jnp.concatenate([base, yaw_quat(yaw), jnp.zeros(4)])
