"""Failure labels: base contact with the terrain, falls, and (for platforms that need it) stalls.

As the authors do, only the base (and colliders rigidly attached to it, such as hip boxes) counts: legs
and feet touch the terrain all the time. The tests are geometric, against the same ``HeightGrid`` the
physics uses as its hfield, so both backends label alike. All functions work on one env (callers vmap);
``failure_step`` is the one the env calls every control tick.
"""

from __future__ import annotations

import dataclasses
import functools
import math

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from flax import struct

from fdm_jax.geometry import rotate_2d
from fdm_jax.robots.sensors import BaseState
from fdm_jax.terrain.grid import HeightGrid, height_at


@struct.dataclass
class BoxColliders:
    """Boxes rigidly attached to the base, axis-aligned with the base frame.

    half_size: [B, 3] m, half extents along base x, y, z. offset_base: [B, 3] m, box centres in the base frame.
    """

    half_size: jnp.ndarray
    offset_base: jnp.ndarray

    @classmethod
    def from_model(cls, model: mujoco.MjModel, body: str) -> "BoxColliders":
        """The colliding box geoms of ``body`` (contype or conaffinity set), as the physics sees them."""
        body_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, body)
        if body_id < 0:
            raise ValueError(f"BoxColliders.from_model: no body named {body!r} in the model")
        ids = [g for g in range(model.ngeom)
               if model.geom_bodyid[g] == body_id and model.geom_type[g] == mujoco.mjtGeom.mjGEOM_BOX
               and (model.geom_contype[g] or model.geom_conaffinity[g])]
        if not ids:
            raise ValueError(f"BoxColliders.from_model: body {body!r} has no colliding box geom; "
                             "failure detection needs the base collider as a box")
        for g in ids:
            if not np.allclose(model.geom_quat[g], (1, 0, 0, 0), atol=1e-6):
                raise ValueError(f"BoxColliders.from_model: box geom {g} of {body!r} is rotated in its body "
                                 f"(quat {model.geom_quat[g]}); align base colliders with the base frame")
        return cls(jnp.asarray(model.geom_size[ids], jnp.float32), jnp.asarray(model.geom_pos[ids], jnp.float32))


@dataclasses.dataclass(frozen=True)
class StallConfig:
    """A stall: commanded forward, not moving, an obstacle ahead, for ``duration`` s.

    min_command: m/s forward command below which nothing counts as pushing.
    progress_fraction: the robot is stuck when its forward speed is below this fraction of the command.
    reach: m ahead of the base origin searched for an obstacle; half_width: m to each side of the heading.
    obstacle_height: m the terrain must rise above the ground under the base to count as an obstacle.
    n_ahead, n_across: samples along and across the searched strip.
    """

    min_command: float = 0.2
    progress_fraction: float = 0.25
    duration: float = 1.0
    reach: float = 0.6
    half_width: float = 0.25
    obstacle_height: float = 0.1
    n_ahead: int = 13
    n_across: int = 5


@dataclasses.dataclass(frozen=True)
class FailureConfig:
    """Thresholds of every failure cause.

    contact_margin: m; a box point counts as touching the terrain when the terrain comes within this
    distance below it (see ``base_penetration``). max_tilt_deg: a fall beyond this tilt from upright.
    box_samples: lattice points per box axis (x, y, z) tested against the terrain.
    stall_enabled: whether stalls count (for platforms that can be pressed against an obstacle without
    their base touching it, such as the wheeled one).
    """

    contact_margin: float = 0.01
    max_tilt_deg: float = 60.0
    box_samples: tuple[int, int, int] = (9, 5, 3)
    stall_enabled: bool = False
    stall: StallConfig = StallConfig()

    def __post_init__(self):
        if min(self.box_samples) < 2:
            raise ValueError(f"FailureConfig.box_samples = {self.box_samples}: need at least 2 per axis so "
                             "every face of the box is sampled")
        if not 0 < self.max_tilt_deg < 180:
            raise ValueError(f"FailureConfig.max_tilt_deg = {self.max_tilt_deg}: must be in (0, 180)")


def _box_lattice(n: tuple[int, int, int]) -> np.ndarray:
    """[nx * ny * nz, 3] points of a lattice over the unit cube [-1, 1]^3, corners and faces included."""
    axes = [np.linspace(-1.0, 1.0, k) for k in n]
    return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3).astype(np.float32)


def base_penetration(grid: HeightGrid, pos_world: jnp.ndarray, rot_world_from_base: jnp.ndarray,
                     box_half: jnp.ndarray, box_offset: jnp.ndarray, margin: float,
                     samples: tuple[int, int, int] = FailureConfig.box_samples) -> jnp.ndarray:
    """[] bool: does the terrain reach into (or within ``margin`` of) one base box?

    The terrain is a height field: it occupies every point at or below its surface. So it occupies part of
    the box exactly when, at some point of the box's footprint, the terrain height is above the box's lowest
    point on that vertical line. This covers both ways a base meets terrain: resting on the ground or a
    stair edge (vertical overlap) and pushing into a wall or pillar (a wall is a tall column of high cells;
    once the box's front reaches into the wall's footprint, the terrain there stands far above the box
    bottom, amplified by the wall's steepness, so even a millimetre of horizontal overlap shows).
    It is tested on a lattice of ``samples`` points over the box (all faces and the bottom edges included,
    which hold the lowest points while the box is less than 90 deg from upright): contact when
    terrain height > point z - margin at any of them.

    margin > 0 widens the box: physics resolves contacts with millimetres of overlap, so a zero margin
    would miss a base resting on terrain; a centimetre stays far from anything the base meets in normal
    walking (the feet never reach up to the base). The lattice spacing bounds the narrowest obstacle seen
    by an edge (about 0.1 m across the body with the defaults).

    pos_world: [3] base origin; rot_world_from_base: [3, 3]; box_half, box_offset: [3] m, base frame.
    """
    points_base = box_offset + box_half * jnp.asarray(_box_lattice(samples))
    points_world = pos_world + points_base @ rot_world_from_base.T
    return jnp.any(height_at(grid, points_world[:, :2]) > points_world[:, 2] - margin)


def tilted(rot_world_from_base: jnp.ndarray, max_tilt_deg: float = FailureConfig.max_tilt_deg) -> jnp.ndarray:
    """[] bool: the base z axis is more than ``max_tilt_deg`` from the world's vertical (a fall)."""
    return rot_world_from_base[2, 2] < math.cos(math.radians(max_tilt_deg))


def obstacle_ahead(grid: HeightGrid, pos_world: jnp.ndarray, yaw: jnp.ndarray,
                   cfg: StallConfig = StallConfig()) -> jnp.ndarray:
    """[] bool: within ``reach`` m ahead (a strip ``2 half_width`` wide along the heading ``yaw``), the
    terrain rises more than ``obstacle_height`` above the ground under the base origin ``pos_world`` [3]."""
    along = np.linspace(0.0, cfg.reach, cfg.n_ahead)
    across = np.linspace(-cfg.half_width, cfg.half_width, cfg.n_across)
    a, b = (jnp.asarray(v, jnp.float32) for v in np.meshgrid(along, across))
    xy = pos_world[:2] + rotate_2d(jnp.stack([a, b], axis=-1), yaw)
    rise = height_at(grid, xy) - height_at(grid, pos_world[:2])
    return jnp.any(rise > cfg.obstacle_height)


def update_stall(stall_time: jnp.ndarray, command: jnp.ndarray, lin_vel_base: jnp.ndarray,
                 obstacle: jnp.ndarray, dt: float, cfg: StallConfig = StallConfig()) -> tuple[jnp.ndarray, jnp.ndarray]:
    """One tick of the stall timer.

    stall_time: [] s spent pushing so far; command: [3] (vx, vy, yaw rate); lin_vel_base: [3] m/s;
    obstacle: [] bool from ``obstacle_ahead``; dt: s since the last call.
    Returns (stall_time, stalled): the timer grows while the robot is commanded forward faster than
    ``min_command``, moves forward slower than ``progress_fraction`` of it and faces an obstacle, and
    restarts from zero otherwise; stalled once it reaches ``duration``.
    """
    pushing = (command[0] > cfg.min_command) & (lin_vel_base[0] < cfg.progress_fraction * command[0]) & obstacle
    stall_time = jnp.where(pushing, stall_time + dt, 0.0)
    return stall_time, stall_time >= cfg.duration


@struct.dataclass
class FailureFlags:
    """This tick's failure causes, each [] bool."""

    contact: jnp.ndarray
    fall: jnp.ndarray
    stall: jnp.ndarray

    @property
    def any(self) -> jnp.ndarray:
        return self.contact | self.fall | self.stall


@struct.dataclass
class FailureState:
    """Per-env failure memory. stall_time: [] s; failed: [] bool, true from the first failing tick on."""

    stall_time: jnp.ndarray
    failed: jnp.ndarray

    @classmethod
    def initial(cls) -> "FailureState":
        return cls(jnp.zeros((), jnp.float32), jnp.zeros((), bool))


def failure_step(state: FailureState, grid: HeightGrid, base: BaseState, command: jnp.ndarray,
                 colliders: BoxColliders, dt: float, cfg: FailureConfig = FailureConfig()
                 ) -> tuple[FailureState, FailureFlags]:
    """Check every failure cause for one env at one control tick.

    base: the base state now; command: [3] the command being followed; colliders: the base's boxes;
    dt: s since the last tick. Returns the updated state (``failed`` is sticky: once set it stays, so the
    env can stop and freeze its labels) and this tick's flags.
    """
    box_contact = functools.partial(base_penetration, margin=cfg.contact_margin, samples=cfg.box_samples)
    per_box = jax.vmap(box_contact, in_axes=(None, None, None, 0, 0))(
        grid, base.pos_world, base.rot_world_from_base, colliders.half_size, colliders.offset_base)
    contact = jnp.any(per_box)
    fall = tilted(base.rot_world_from_base, cfg.max_tilt_deg)
    if cfg.stall_enabled:
        ahead = obstacle_ahead(grid, base.pos_world, base.yaw, cfg.stall)
        stall_time, stall = update_stall(state.stall_time, command, base.lin_vel_base, ahead, dt, cfg.stall)
    else:
        stall_time, stall = state.stall_time, jnp.zeros((), bool)
    flags = FailureFlags(contact=contact, fall=fall, stall=stall)
    return FailureState(stall_time=stall_time, failed=state.failed | flags.any), flags
