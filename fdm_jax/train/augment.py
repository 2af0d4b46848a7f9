"""Train-time augmentation of raw inputs (docs/reference.md, Loss and training: augmentation).

Uniform noise on proprioception and the height scan, missing patches (rotated rectangles at the scan's edges
set to no-hit) and occlusion (cells not in line of sight from any camera set to no-hit) on a share of the
windows. Everything is pure JAX on a batch, driven by an explicit key, so it runs inside the jitted step.
"""

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np

from fdm_jax.blocks import map_in_chunks
from fdm_jax.keys import check_key

NO_HIT = 1.5  # height-scan value where nothing was measured
SCAN_BASE_OFFSET_M = 0.5  # scan value = terrain z + 0.5 - base z
# Windows per line-of-sight block: their [8, cells, samples] ray heights stay in cache (batch 1024 at once:
# 0.20 s, in blocks of 8: 0.14 s).
OCCLUSION_CHUNK = 8


@dataclasses.dataclass(frozen=True)
class ScanGeometry:
    """Robot-centred height-scan grid: rows = y, cols = x (docs/reference.md, Observations)."""

    x_min_m: float = -0.5
    y_min_m: float = -2.95
    resolution_m: float = 0.1
    shape: tuple[int, int] = (60, 46)

    def cell_xy(self) -> np.ndarray:
        """[rows, cols, 2] base-frame (x, y) of every cell."""
        rows, cols = np.meshgrid(np.arange(self.shape[0]), np.arange(self.shape[1]), indexing="ij")
        return np.stack(
            [self.x_min_m + self.resolution_m * cols, self.y_min_m + self.resolution_m * rows], axis=-1
        )


@dataclasses.dataclass(frozen=True)
class AugmentConfig:
    """Half-widths of the uniform noise and parameters of the scan artefacts."""

    projected_gravity_noise: float = 0.05
    lin_vel_noise: float = 0.1
    ang_vel_noise: float = 0.2
    joint_pos_noise: float = 0.01
    joint_vel_noise: float = 1.5
    height_scan_noise: float = 0.1
    max_missing_patches: int = 3
    patch_size_m: tuple[float, float] = (0.3, 1.2)
    occluded_fraction: float = 0.5
    # Depth cameras (x, y, z) in the base frame, z relative to the base; front and back as on ANYmal.
    camera_origins_base_m: tuple[tuple[float, float, float], ...] = ((0.4, 0.0, 0.1), (-0.4, 0.0, 0.1))
    occlusion_step_m: float = 0.1  # spacing of the line-of-sight samples on the longest ray: one cell
    occlusion_tolerance_m: float = 0.02
    geometry: ScanGeometry = ScanGeometry()


def proprio_noise_scale(cfg: AugmentConfig, proprio_dim: int) -> np.ndarray:
    """[P] half-widths for the layout command 3, gravity 3, lin vel 3, ang vel 3, joint pos J, joint vel J,
    last action J, second-last action J (commands and actions are known exactly: no noise)."""
    joints, rest = divmod(proprio_dim - 12, 4)
    if rest or joints < 0:
        raise ValueError(f"proprio_dim {proprio_dim} is not 12 + 4 * joints; check the dataset's history_proprio")
    parts = [
        (3, 0.0),
        (3, cfg.projected_gravity_noise),
        (3, cfg.lin_vel_noise),
        (3, cfg.ang_vel_noise),
        (joints, cfg.joint_pos_noise),
        (joints, cfg.joint_vel_noise),
        (2 * joints, 0.0),
    ]
    return np.concatenate([np.full(n, scale, np.float32) for n, scale in parts])


def occlusion_ray_samples(cfg: AugmentConfig) -> tuple[np.ndarray, np.ndarray]:
    """Static part of the line-of-sight test.

    For every camera c, cell and sample fraction s along the ray from the camera to the cell, the flat index
    of the scan cell under the sample (the extra index rows*cols where it falls outside the scan).

    Returns:
      (sample_index [C, cells, S] int32, fraction [S]).
    """
    geo = cfg.geometry
    cells = geo.cell_xy().reshape(-1, 2)
    cams = np.asarray(cfg.camera_origins_base_m)[:, :2]
    longest_ray_m = np.max(np.linalg.norm(cells[None] - cams[:, None], axis=-1))
    samples = int(np.ceil(longest_ray_m / cfg.occlusion_step_m))
    fraction = (np.arange(samples) + 0.5) / samples
    points = cams[:, None, None] + fraction[None, None, :, None] * (cells[None, :, None] - cams[:, None, None])
    col = np.round((points[..., 0] - geo.x_min_m) / geo.resolution_m).astype(np.int64)
    row = np.round((points[..., 1] - geo.y_min_m) / geo.resolution_m).astype(np.int64)
    inside = (row >= 0) & (row < geo.shape[0]) & (col >= 0) & (col < geo.shape[1])
    index = np.where(inside, row * geo.shape[1] + col, geo.shape[0] * geo.shape[1])
    return index.astype(np.int32), fraction.astype(np.float32)


def occlusion_mask(height_scan: jnp.ndarray, cfg: AugmentConfig) -> jnp.ndarray:
    """Cells that no camera sees (a wall or step hides what lies behind it).

    Args:
      height_scan: [N, rows, cols] scan values (terrain z + 0.5 - base z).

    Returns:
      occluded [N, rows, cols] bool: for every camera, some terrain along the ray rises above it.
    """
    index, fraction = occlusion_ray_samples(cfg)
    n = height_scan.shape[0]
    terrain_z = height_scan.reshape(n, -1) - SCAN_BASE_OFFSET_M
    # Outside the scan nothing is known to block the ray.
    padded = jnp.concatenate([terrain_z, jnp.full((n, 1), -jnp.inf, terrain_z.dtype)], axis=1)
    camera_z = jnp.asarray(np.asarray(cfg.camera_origins_base_m)[:, 2], terrain_z.dtype)[:, None, None]
    blocked = []
    for c in range(index.shape[0]):
        along = padded[:, index[c]]  # [N, cells, S]
        ray_z = camera_z[c] + fraction * (terrain_z[..., None] - camera_z[c])
        blocked.append(jnp.any(along > ray_z + cfg.occlusion_tolerance_m, axis=-1))
    return jnp.all(jnp.stack(blocked), axis=0).reshape(height_scan.shape)


def missing_patch_mask(key: jax.Array, n: int, cfg: AugmentConfig) -> jnp.ndarray:
    """Up to `max_missing_patches` rotated rectangles centred on the scan's border, per window.

    Returns:
      missing [n, rows, cols] bool.
    """
    geo = cfg.geometry
    cells = jnp.asarray(geo.cell_xy(), jnp.float32)
    k = cfg.max_missing_patches
    keys = jax.random.split(key, 5)
    width_x = geo.resolution_m * (geo.shape[1] - 1)
    width_y = geo.resolution_m * (geo.shape[0] - 1)
    # A point on a random edge: bottom, top (y fixed) or left, right (x fixed).
    side = jax.random.randint(keys[0], (n, k), 0, 4)
    along = jax.random.uniform(keys[4], (n, k))
    horizontal = side < 2
    x = jnp.where(horizontal, along * width_x, jnp.where(side == 2, 0.0, width_x))
    y = jnp.where(horizontal, jnp.where(side == 0, 0.0, width_y), along * width_y)
    centre = jnp.stack([x + geo.x_min_m, y + geo.y_min_m], axis=-1)
    half_size = 0.5 * jax.random.uniform(keys[1], (n, k, 2), minval=cfg.patch_size_m[0], maxval=cfg.patch_size_m[1])
    angle = jax.random.uniform(keys[2], (n, k), maxval=jnp.pi)
    active = jax.random.bernoulli(keys[3], 0.5, (n, k))
    offset = cells[None, None] - centre[:, :, None, None]  # [n, k, rows, cols, 2]
    cos, sin = jnp.cos(angle)[..., None, None], jnp.sin(angle)[..., None, None]
    local_x = cos * offset[..., 0] + sin * offset[..., 1]
    local_y = -sin * offset[..., 0] + cos * offset[..., 1]
    inside = (jnp.abs(local_x) <= half_size[..., 0, None, None]) & (jnp.abs(local_y) <= half_size[..., 1, None, None])
    return jnp.any(inside & active[..., None, None], axis=1)


def augment_batch(key: jax.Array, batch: dict, cfg: AugmentConfig) -> dict:
    """Returns the batch with noisy proprioception and an augmented height scan (other fields unchanged).

    batch: `history_proprio` [N, H, P], `height_scan` [N, rows, cols] raw (not yet normalised).
    """
    keys = jax.random.split(check_key(key), 4)
    proprio = batch["history_proprio"]
    scale = jnp.asarray(proprio_noise_scale(cfg, proprio.shape[-1]))
    proprio = proprio + scale * jax.random.uniform(keys[0], proprio.shape, minval=-1.0, maxval=1.0)

    scan = jnp.asarray(batch["height_scan"])
    n = scan.shape[0]
    noise = cfg.height_scan_noise * jax.random.uniform(keys[1], scan.shape, minval=-1.0, maxval=1.0)
    hit = scan < NO_HIT
    noisy = jnp.where(hit, jnp.clip(scan + noise, -1.0, NO_HIT), NO_HIT)
    # The line-of-sight test is the costly part, so it runs on exactly occluded_fraction of the batch: rows
    # drawn afresh each step (the loader sorts a batch's indices, so a fixed share of rows would always
    # occlude the same end of the index range).
    n_occluded = int(round(cfg.occluded_fraction * n))
    occluded = jnp.zeros(scan.shape, bool)
    if n_occluded:
        rows = jax.random.permutation(keys[3], n)[:n_occluded]
        hidden = map_in_chunks(functools.partial(occlusion_mask, cfg=cfg), scan[rows], OCCLUSION_CHUNK)
        occluded = occluded.at[rows].set(hidden)
    missing = missing_patch_mask(keys[2], n, cfg)
    scan = jnp.where(occluded | missing, NO_HIT, noisy)
    return {**batch, "history_proprio": proprio, "height_scan": scan}
