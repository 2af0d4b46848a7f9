"""The quadruped leg's kinematics, in jax.numpy (rotations: `fdm_jax.geometry`).

Frames: ``world`` (z up), ``heading`` (origin at the base, yawed with it, z up), ``base`` (the base body).
A leg is HAA (about base x), then HFE and KFE (about the thigh's y); at zero angles the leg points straight
down and a positive HFE angle swings the foot backwards. The knees point inwards, as on ANYmal: the front
knees bend backwards (KFE < 0), the hind knees forwards (KFE > 0). With all knees one way, the legs'
compliance under the trot's vertical load pushes the body steadily that way; in each diagonal pair the
two cancel.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from fdm_jax.geometry import rotation_from_quat


@dataclasses.dataclass(frozen=True)
class QuadrupedGeometry:
    """Leg layout of ``quadruped.xml`` (legs in the order LF, RF, LH, RH); a test checks it against the MJCF.

    hip_pos_base: HAA joint positions in the base frame, metres.
    hip_lateral_offset: HAA -> HFE offset along the HAA-rotated y axis, metres (outwards).
    knee_direction: sign of each leg's KFE angle (-1: knee bends backwards).
    """

    hip_pos_base: tuple[tuple[float, float, float], ...] = (
        (0.2, 0.12, 0.0), (0.2, -0.12, 0.0), (-0.2, 0.12, 0.0), (-0.2, -0.12, 0.0))
    hip_lateral_offset: tuple[float, ...] = (0.08, -0.08, 0.08, -0.08)
    knee_direction: tuple[float, ...] = (-1.0, -1.0, 1.0, 1.0)
    thigh_length: float = 0.3
    shank_length: float = 0.3
    foot_radius: float = 0.03

    @property
    def hips(self) -> jnp.ndarray:
        """[4, 3] HAA positions, base frame."""
        return jnp.array(self.hip_pos_base)

    @property
    def lateral(self) -> jnp.ndarray:
        """[4] HAA -> HFE lateral offsets."""
        return jnp.array(self.hip_lateral_offset)

    @property
    def knees(self) -> jnp.ndarray:
        """[4] KFE signs."""
        return jnp.array(self.knee_direction)

    @property
    def nominal_feet_base(self) -> jnp.ndarray:
        """[4, 3] feet straight under the HFE joints at z = 0 (base frame)."""
        return self.hips + jnp.stack([jnp.zeros(4), self.lateral, jnp.zeros(4)], axis=-1)


def _leg_point(l1: float, l2: float, q_leg: jnp.ndarray, lateral) -> jnp.ndarray:
    """The point l2 along the shank of a leg with thigh l1, relative to the HAA joint (base-frame axes)."""
    haa, hfe, kfe = q_leg
    x = -(l1 * jnp.sin(hfe) + l2 * jnp.sin(hfe + kfe))
    z_leg = -(l1 * jnp.cos(hfe) + l2 * jnp.cos(hfe + kfe))
    y = lateral * jnp.cos(haa) - z_leg * jnp.sin(haa)
    z = lateral * jnp.sin(haa) + z_leg * jnp.cos(haa)
    return jnp.array([x, y, z])


def leg_forward(geometry: QuadrupedGeometry, q_leg: jnp.ndarray, lateral) -> jnp.ndarray:
    """Foot centre relative to the HAA joint (base-frame axes) for joint angles [3] (HAA, HFE, KFE) -> [3]."""
    return _leg_point(geometry.thigh_length, geometry.shank_length, q_leg, lateral)


def leg_inverse(geometry: QuadrupedGeometry, foot_rel_hip: jnp.ndarray, lateral, knee) -> jnp.ndarray:
    """Joint angles [3] (HAA, HFE, KFE) that put the foot at ``foot_rel_hip`` [3] (relative to HAA, base axes),
    for a leg whose KFE angle has the sign ``knee``.

    Out-of-reach targets are pulled onto the reachable shell along the same direction, so the leg stretches
    (or folds) towards them instead of producing NaNs.
    """
    l1, l2 = geometry.thigh_length, geometry.shank_length
    fx, fy, fz = foot_rel_hip
    r_sq = fy * fy + fz * fz
    z_leg = -jnp.sqrt(jnp.maximum(r_sq - lateral * lateral, 1e-6))
    haa = jnp.arctan2(fz, fy) - jnp.arctan2(z_leg, lateral)
    haa = jnp.arctan2(jnp.sin(haa), jnp.cos(haa))
    dist = jnp.clip(jnp.sqrt(fx * fx + z_leg * z_leg), 0.15, l1 + l2 - 1e-3)
    cos_knee = (dist * dist - l1 * l1 - l2 * l2) / (2 * l1 * l2)
    kfe = knee * jnp.arccos(jnp.clip(cos_knee, -1.0, 1.0))
    hfe = jnp.arctan2(-fx, -z_leg) - jnp.arctan2(l2 * jnp.sin(kfe), l1 + l2 * jnp.cos(kfe))
    return jnp.array([haa, hfe, kfe])


def legs_forward(geometry: QuadrupedGeometry, joints: jnp.ndarray) -> jnp.ndarray:
    """[12] joint angles (legs LF, RF, LH, RH) -> [4, 3] foot centres in the base frame."""
    rel = jax.vmap(leg_forward, in_axes=(None, 0, 0))(geometry, joints.reshape(4, 3), geometry.lateral)
    return geometry.hips + rel


def _to_world(qpos: jnp.ndarray, points_base: jnp.ndarray) -> jnp.ndarray:
    return qpos[0:3] + points_base @ rotation_from_quat(qpos[3:7]).T


def feet_world(geometry: QuadrupedGeometry, qpos: jnp.ndarray) -> jnp.ndarray:
    """qpos [19] -> [4, 3] foot centres, world frame."""
    return _to_world(qpos, legs_forward(geometry, qpos[7:19]))


def knees_world(geometry: QuadrupedGeometry, qpos: jnp.ndarray) -> jnp.ndarray:
    """qpos [19] -> [4, 3] knee (KFE) joints, world frame."""
    rel = jax.vmap(lambda q, lat: _leg_point(geometry.thigh_length, 0.0, q, lat))(
        qpos[7:19].reshape(4, 3), geometry.lateral)
    return _to_world(qpos, geometry.hips + rel)


def legs_inverse(geometry: QuadrupedGeometry, feet_base: jnp.ndarray) -> jnp.ndarray:
    """[4, 3] foot targets in the base frame -> [12] joint angles."""
    q = jax.vmap(leg_inverse, in_axes=(None, 0, 0, 0))(geometry, feet_base - geometry.hips, geometry.lateral,
                                                     geometry.knees)
    return q.reshape(12)


def legs_jacobian(geometry: QuadrupedGeometry, joints: jnp.ndarray) -> jnp.ndarray:
    """[12] joint angles -> [4, 3, 3] d(foot relative to hip, base axes) / d(leg joints)."""
    jac = jax.jacfwd(leg_forward, argnums=1)
    return jax.vmap(jac, in_axes=(None, 0, 0))(geometry, joints.reshape(4, 3), geometry.lateral)
