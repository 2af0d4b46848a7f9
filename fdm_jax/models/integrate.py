"""The models' prediction step and the paper's residual formulation over the shared SE(2) integration.

Poses come out in the base frame at t0 as (x, y, sin yaw, cos yaw), the layout of `future_pose` in the
datasets (`fdm_jax.geometry.integrate_velocities`).
"""

import jax.numpy as jnp

from fdm_jax.geometry import integrate_velocities

PREDICTION_DT_S = 0.5  # docs/reference.md, Timing: each command is held for one 0.5 s prediction step.


def residual_poses(
    commands: jnp.ndarray, corrections: jnp.ndarray, dt: float = PREDICTION_DT_S
) -> jnp.ndarray:
    """Poses from commands plus learned velocity corrections (the paper's residual formulation).

    Args:
      commands: [..., T, 3] commanded twists (vx, vy, yaw rate), base frame.
      corrections: [..., T, 3] predicted differences between the achieved and the commanded twist.
      dt: seconds per step.

    Returns:
      pose_t0 [..., T, 4] as in `fdm_jax.geometry.integrate_velocities`.
    """
    return integrate_velocities(commands + corrections, dt)
