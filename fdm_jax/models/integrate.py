"""SE(2) integration of base-frame velocity sequences into poses (shared by the FDM and constant velocity).

Each prediction step k holds a base-frame twist v_k = (vx, vy, yaw rate) for `dt` seconds. The step's
displacement (vx, vy) * dt is expressed in the base frame at the start of the step, so it is rotated by the
yaw reached after the previous step; the yaw itself is the cumulative sum of yaw rate * dt. Poses come out
in the base frame at t0 as (x, y, sin yaw, cos yaw), the layout of `future_pose` in the datasets.
"""

import jax.numpy as jnp

PREDICTION_DT_S = 0.5  # REFERENCE.md, Timing: each command is held for one 0.5 s prediction step.


def integrate_velocities(vel_base: jnp.ndarray, dt: float = PREDICTION_DT_S) -> jnp.ndarray:
    """Integrates held twists into poses.

    Args:
      vel_base: [..., T, 3] twists (vx m/s, vy m/s, yaw rate rad/s), each held for `dt` seconds, in the
        base frame at the start of its step.
      dt: seconds per step.

    Returns:
      pose_t0 [..., T, 4]: (x m, y m, sin yaw, cos yaw) at the end of each step, base frame at t0.
    """
    yaw_end = jnp.cumsum(vel_base[..., 2] * dt, axis=-1)
    yaw_start = jnp.concatenate([jnp.zeros_like(yaw_end[..., :1]), yaw_end[..., :-1]], axis=-1)
    cos_start, sin_start = jnp.cos(yaw_start), jnp.sin(yaw_start)
    step_x = vel_base[..., 0] * dt
    step_y = vel_base[..., 1] * dt
    x = jnp.cumsum(cos_start * step_x - sin_start * step_y, axis=-1)
    y = jnp.cumsum(sin_start * step_x + cos_start * step_y, axis=-1)
    return jnp.stack([x, y, jnp.sin(yaw_end), jnp.cos(yaw_end)], axis=-1)


def residual_poses(
    commands: jnp.ndarray, corrections: jnp.ndarray, dt: float = PREDICTION_DT_S
) -> jnp.ndarray:
    """Poses from commands plus learned velocity corrections (the paper's residual formulation).

    Args:
      commands: [..., T, 3] commanded twists (vx, vy, yaw rate), base frame.
      corrections: [..., T, 3] predicted differences between the achieved and the commanded twist.
      dt: seconds per step.

    Returns:
      pose_t0 [..., T, 4] as in `integrate_velocities`.
    """
    return integrate_velocities(commands + corrections, dt)
