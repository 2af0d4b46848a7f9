"""Rotations and SE(2) poses in jax.numpy: the one copy that robots, sensors, models and the planner share.

Conventions: quaternions are (w, x, y, z); ``rot_a_from_b`` maps b-frame vectors to frame a; yaw is
counter-clockwise about z; an SE(2) pose in a dataset is (x m, y m, sin yaw, cos yaw).
"""

from __future__ import annotations

import jax.numpy as jnp

# --- 3D rotations -------------------------------------------------------------------------------------


def yaw_quat(yaw) -> jnp.ndarray:
    """[4] quaternion (w, x, y, z) of a rotation by ``yaw`` (rad) about world z."""
    return jnp.array([jnp.cos(yaw / 2), 0.0, 0.0, jnp.sin(yaw / 2)])


def rotation_from_quat(quat_wxyz: jnp.ndarray) -> jnp.ndarray:
    """[4] quaternion (w, x, y, z; normalised here) -> [3, 3] rotation matrix."""
    w, x, y, z = quat_wxyz / jnp.linalg.norm(quat_wxyz)
    return jnp.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def matrix_to_rpy(rot: jnp.ndarray) -> jnp.ndarray:
    """[3, 3] rotation -> [3] (roll, pitch, yaw), with rot = Rz(yaw) Ry(pitch) Rx(roll)."""
    roll = jnp.arctan2(rot[2, 1], rot[2, 2])
    pitch = jnp.arcsin(jnp.clip(-rot[2, 0], -1.0, 1.0))
    yaw = jnp.arctan2(rot[1, 0], rot[0, 0])
    return jnp.array([roll, pitch, yaw])


def rpy_to_matrix(roll, pitch, yaw) -> jnp.ndarray:
    """(roll, pitch, yaw) rad -> [3, 3] Rz(yaw) Ry(pitch) Rx(roll)."""
    cr, sr = jnp.cos(roll), jnp.sin(roll)
    cp, sp = jnp.cos(pitch), jnp.sin(pitch)
    cy, sy = jnp.cos(yaw), jnp.sin(yaw)
    rz = jnp.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]])
    ry = jnp.array([[cp, 0.0, sp], [0.0, 1.0, 0.0], [-sp, 0.0, cp]])
    rx = jnp.array([[1.0, 0.0, 0.0], [0.0, cr, -sr], [0.0, sr, cr]])
    return rz @ ry @ rx


# --- SE(2) --------------------------------------------------------------------------------------------


def rotate_2d(xy: jnp.ndarray, angle) -> jnp.ndarray:
    """[..., 2] vectors rotated counter-clockwise by ``angle`` rad (broadcast against the leading dims)."""
    c, s = jnp.cos(angle), jnp.sin(angle)
    return jnp.stack([c * xy[..., 0] - s * xy[..., 1], s * xy[..., 0] + c * xy[..., 1]], axis=-1)


def pose_in_frame(xy_world: jnp.ndarray, yaw: jnp.ndarray, ref_xy: jnp.ndarray, ref_yaw: jnp.ndarray) -> jnp.ndarray:
    """SE(2) poses expressed in a reference frame: the one relative-pose function of the project.

    xy_world: [..., 2] m and yaw: [...] rad, poses in the world frame.
    ref_xy: [2] m and ref_yaw: [] rad, the reference pose in the world frame (anything that broadcasts
    against the leading dims also works).
    Returns [..., 4]: (x, y, sin(yaw), cos(yaw)) of each pose in the reference frame.
    """
    c, s = jnp.cos(ref_yaw), jnp.sin(ref_yaw)
    dx = xy_world[..., 0] - ref_xy[..., 0]
    dy = xy_world[..., 1] - ref_xy[..., 1]
    rel_yaw = yaw - ref_yaw
    return jnp.stack([c * dx + s * dy, -s * dx + c * dy, jnp.sin(rel_yaw), jnp.cos(rel_yaw)], axis=-1)


def integrate_velocities(vel_base: jnp.ndarray, dt: float) -> jnp.ndarray:
    """Integrates held base-frame twists into poses.

    Each step k holds a twist v_k = (vx, vy, yaw rate) for ``dt`` seconds. Its displacement (vx, vy) dt is
    expressed in the base frame at the start of the step, so it is rotated by the yaw reached after the
    previous step; the yaw itself is the cumulative sum of yaw rate * dt.

    Args:
      vel_base: [..., T, 3] twists (vx m/s, vy m/s, yaw rate rad/s).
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


def mean_pose(poses: jnp.ndarray) -> jnp.ndarray:
    """The mean of K SE(2) poses [K, ..., 4] (x, y, sin yaw, cos yaw) -> [..., 4]: the mean position and the
    circular mean heading (the mean unit vector, normalised; averaging angles would wrap at +-pi)."""
    xy = jnp.mean(poses[..., :2], axis=0)
    heading = jnp.mean(poses[..., 2:4], axis=0)
    heading = heading / jnp.maximum(jnp.linalg.norm(heading, axis=-1, keepdims=True), 1e-6)
    return jnp.concatenate([xy, heading], axis=-1)
