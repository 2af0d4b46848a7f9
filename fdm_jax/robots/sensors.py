"""What the robot senses: base kinematics, proprioception, the height scan and the 2D lidar.

Every function here works on one env (callers ``jax.vmap`` over envs) and is pure JAX, so the MJX and
MuJoCo backends share it. Frames: ``*_world`` is the fixed world frame (z up), ``*_base`` the robot's
base frame (x forward, y left, z up). The terrain is a ``HeightGrid`` read with its bilinear
``height_at``: the height scan samples it at points around the base, the lidar marches rays through it.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from fdm_jax.geometry import rotate_2d, rotation_from_quat
from fdm_jax.terrain.grid import HeightGrid, height_at

_GRAVITY_WORLD = (0.0, 0.0, -1.0)


# ---------------------------------------------------------------------------------------------------
# Base kinematics and proprioception
# ---------------------------------------------------------------------------------------------------


@struct.dataclass
class BaseState:
    """Pose and velocity of the robot's base, as sensors and failure checks read them.

    pos_world: [3] m. quat_wxyz: [4] unit quaternion, world from base.
    rot_world_from_base: [3, 3] (columns are the base axes in world coordinates).
    yaw: [] rad, heading of the base x axis projected on the world xy plane.
    lin_vel_base: [3] m/s. ang_vel_base: [3] rad/s.
    projected_gravity: [3] gravity direction (unit) in the base frame; (0, 0, -1) when level.
    """

    pos_world: jnp.ndarray
    quat_wxyz: jnp.ndarray
    rot_world_from_base: jnp.ndarray
    yaw: jnp.ndarray
    lin_vel_base: jnp.ndarray
    ang_vel_base: jnp.ndarray
    projected_gravity: jnp.ndarray


def base_kinematics(qpos: jnp.ndarray, qvel: jnp.ndarray) -> BaseState:
    """Base state from a MuJoCo free joint at the start of qpos/qvel.

    qpos: [nq] with qpos[0:3] position (world) and qpos[3:7] quaternion wxyz.
    qvel: [nv] with qvel[0:3] linear velocity in the WORLD frame and qvel[3:6] angular velocity in the
    BASE frame (MuJoCo's free-joint convention).
    """
    rot = rotation_from_quat(qpos[3:7])
    return BaseState(
        pos_world=qpos[0:3],
        quat_wxyz=qpos[3:7],
        rot_world_from_base=rot,
        yaw=jnp.arctan2(rot[1, 0], rot[0, 0]),
        lin_vel_base=rot.T @ qvel[0:3],
        ang_vel_base=qvel[3:6],
        projected_gravity=rot.T @ jnp.asarray(_GRAVITY_WORLD, rot.dtype),
    )


def proprio_dim(n_joints: int) -> int:
    """Length of the proprioception vector for a platform with ``n_joints`` actuated joints."""
    return 12 + 4 * n_joints


def proprioception(base: BaseState, joint_pos: jnp.ndarray, joint_vel: jnp.ndarray, command: jnp.ndarray,
                   last_action: jnp.ndarray, prev_action: jnp.ndarray) -> jnp.ndarray:
    """The proprioceptive measurement vector, in docs/reference.md order.

    joint_pos, joint_vel, last_action (applied at this tick), prev_action (the one before): [J].
    command: [3] (vx m/s, vy m/s, yaw rate rad/s), base frame.
    Returns [12 + 4 J]: command 3, projected gravity 3, base linear velocity 3, base angular velocity 3,
    joint positions J, joint velocities J, last action J, second-last action J (60 for J = 12).
    """
    return jnp.concatenate([command, base.projected_gravity, base.lin_vel_base, base.ang_vel_base,
                            joint_pos, joint_vel, last_action, prev_action])


@dataclasses.dataclass(frozen=True)
class EnergyConfig:
    """Energy term of the state: scale * sum(torque^2) (docs/reference.md: 1e-3)."""

    scale: float = 1e-3


def energy(joint_torque: jnp.ndarray, cfg: EnergyConfig = EnergyConfig()) -> jnp.ndarray:
    """[J] joint torques (N m) -> [] energy proxy, before the dataset's min-max normalisation."""
    return cfg.scale * jnp.sum(jnp.square(joint_torque), axis=-1)


def _inside(grid: HeightGrid, xy_world: jnp.ndarray) -> jnp.ndarray:
    """[..., 2] -> [...] bool, true where the point lies within the grid's extent (where terrain is known)."""
    return jnp.all((xy_world >= grid.origin) & (xy_world <= grid.extent), axis=-1)


# ---------------------------------------------------------------------------------------------------
# Height scan
# ---------------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class HeightScanConfig:
    """Yaw-aligned grid of terrain samples around the base (docs/reference.md: 60 x 46 at 0.1 m).

    x_range, y_range: (min, max) m in the yaw-aligned base frame, both ends sampled.
    offset: m added to the terrain height before subtracting the base height.
    clip: (min, max) of the output; no_hit: value where the terrain is unknown (outside the grid).
    """

    x_range: tuple[float, float] = (-0.5, 4.0)
    y_range: tuple[float, float] = (-2.95, 2.95)
    resolution: float = 0.1
    offset: float = 0.5
    clip: tuple[float, float] = (-1.0, 1.5)
    no_hit: float = 1.5

    def __post_init__(self):
        for name in ("x_range", "y_range", "clip"):
            lo, hi = getattr(self, name)
            if not lo < hi:
                raise ValueError(f"HeightScanConfig.{name} = {(lo, hi)}: the minimum must be below the maximum")
        if self.resolution <= 0:
            raise ValueError(f"HeightScanConfig.resolution = {self.resolution}: must be positive (metres)")

    @property
    def shape(self) -> tuple[int, int]:
        """(rows along y, columns along x): (60, 46) by default."""
        return (_n_samples(self.y_range, self.resolution), _n_samples(self.x_range, self.resolution))


def _n_samples(span: tuple[float, float], resolution: float) -> int:
    return int(round((span[1] - span[0]) / resolution)) + 1


def scan_points_base(cfg: HeightScanConfig = HeightScanConfig()) -> np.ndarray:
    """[rows, cols, 2] (60, 46, 2) sample points (x, y) in the yaw-aligned base frame, metres.

    Row i is at y = y_range[0] + i * resolution (row 0 is the robot's right, rows increase towards +y,
    the robot's left); column j is at x = x_range[0] + j * resolution (column 0 is behind the robot).
    """
    ny, nx = cfg.shape
    x = cfg.x_range[0] + cfg.resolution * np.arange(nx)
    y = cfg.y_range[0] + cfg.resolution * np.arange(ny)
    xx, yy = np.meshgrid(x, y)
    return np.stack([xx, yy], axis=-1).astype(np.float32)


def height_scan(grid: HeightGrid, pos_world: jnp.ndarray, yaw: jnp.ndarray,
                cfg: HeightScanConfig = HeightScanConfig()) -> jnp.ndarray:
    """The height scan: [rows, cols] = [60, 46], rows along base y (row index increasing with +y), columns
    along base x (increasing forward), laid out as ``scan_points_base``.

    pos_world: [3] base position, m; yaw: [] base heading, rad. The sample points turn with the yaw only
    (a level scan, as from a gravity-aligned elevation map), not with roll or pitch.
    Value = terrain z + offset - base z, clipped to ``cfg.clip``; points outside the grid read ``no_hit``.
    """
    xy = pos_world[:2] + rotate_2d(jnp.asarray(scan_points_base(cfg)), yaw)
    value = jnp.clip(height_at(grid, xy) + cfg.offset - pos_world[2], *cfg.clip)
    return jnp.where(_inside(grid, xy), value, cfg.no_hit)


# ---------------------------------------------------------------------------------------------------
# 2D lidar (the Kim et al. baseline's input)
# ---------------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class LidarConfig:
    """A planar lidar at base height (docs/reference.md: 360 rays at 1 deg, 10 m).

    Ray k points at base yaw + k * 360 / n_rays deg (ray 0 along base +x, counter-clockwise).
    height_offset: m above the base origin of the ray plane. tolerance: m, bound on the hit-distance error
    after refinement.
    """

    n_rays: int = 360
    max_range: float = 10.0
    height_offset: float = 0.0
    tolerance: float = 0.01

    def __post_init__(self):
        if self.n_rays < 1:
            raise ValueError(f"LidarConfig.n_rays = {self.n_rays}: needs at least one ray")
        if self.max_range <= 0 or self.tolerance <= 0:
            raise ValueError(f"LidarConfig max_range = {self.max_range}, tolerance = {self.tolerance}: "
                             "both must be positive (metres)")


# Samples marched per scan iteration: enough work per iteration to amortise the loop, small enough that
# a batch of thousands of envs keeps its temporaries in a few tens of MB.
_LIDAR_CHUNK = 8


def lidar(grid: HeightGrid, pos_world: jnp.ndarray, yaw: jnp.ndarray, cfg: LidarConfig = LidarConfig()) -> jnp.ndarray:
    """[n_rays] hit distance / max_range in [0, 1]; 1.0 where a ray hits nothing within range.

    pos_world: [3] base position, m; yaw: [] rad. A ray at height z = base z + height_offset hits at the
    first point where the terrain height is >= z; terrain outside the grid is treated as free. Rays are
    marched at half the grid resolution (so any obstacle at least one cell wide is seen), then the hit is
    bisected between the last free and the first blocked sample to within ``cfg.tolerance``.
    """
    n_steps = math.ceil(cfg.max_range / (0.5 * grid.resolution))
    n_chunks = math.ceil((n_steps + 1) / _LIDAR_CHUNK)
    step = cfg.max_range / n_steps
    ray_z = pos_world[2] + cfg.height_offset
    angles = yaw + jnp.arange(cfg.n_rays) * (2 * jnp.pi / cfg.n_rays)
    dirs = jnp.stack([jnp.cos(angles), jnp.sin(angles)], axis=-1)  # [n_rays, 2]

    def blocked(dist):  # dist: [n_rays, ...] m along each ray -> bool
        xy = pos_world[:2] + dist[..., None] * dirs.reshape(cfg.n_rays, *(1,) * (dist.ndim - 1), 2)
        return _inside(grid, xy) & (height_at(grid, xy) >= ray_z) & (dist <= cfg.max_range)

    def march(first_hit, chunk):  # first_hit: [n_rays] int index of the first blocked sample so far
        idx = chunk * _LIDAR_CHUNK + jnp.arange(_LIDAR_CHUNK)
        hit = blocked(jnp.broadcast_to(idx * step, (cfg.n_rays, _LIDAR_CHUNK)))
        chunk_first = jnp.min(jnp.where(hit, idx, n_steps + 1), axis=-1)
        return jnp.minimum(first_hit, chunk_first), None

    first_hit, _ = jax.lax.scan(march, jnp.full(cfg.n_rays, n_steps + 1), jnp.arange(n_chunks))
    found = first_hit <= n_steps

    def bisect(_, bracket):
        lo, hi = bracket
        mid = 0.5 * (lo + hi)
        mid_blocked = blocked(mid)
        return jnp.where(mid_blocked, lo, mid), jnp.where(mid_blocked, mid, hi)

    n_bisect = max(0, math.ceil(math.log2(step / cfg.tolerance)))
    hi = first_hit.astype(jnp.float32) * step
    lo, hi = jax.lax.fori_loop(0, n_bisect, bisect, (jnp.maximum(hi - step, 0.0), hi))
    return jnp.where(found, jnp.clip(0.5 * (lo + hi) / cfg.max_range, 0.0, 1.0), 1.0)
