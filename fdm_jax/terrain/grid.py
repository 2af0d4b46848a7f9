"""The height grid: the one representation of terrain shared by physics, sensors and controllers.

Convention: ``heights[i, j]`` is the terrain height (m) at world point
``(x, y) = (origin[0] + j * resolution, origin[1] + i * resolution)``: rows run along y, columns along x,
and samples sit on grid vertices (which is also how a MuJoCo hfield places its vertices).
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
from flax import struct


@struct.dataclass
class HeightGrid:
    """Terrain as a pytree that jitted code can read.

    heights: [ny, nx] float32, metres.
    origin: [2] world (x, y) of vertex (0, 0), metres.
    resolution: vertex spacing, metres (static).
    """

    heights: jnp.ndarray
    origin: jnp.ndarray
    resolution: float = struct.field(pytree_node=False)

    @classmethod
    def from_numpy(cls, heights: np.ndarray, origin, resolution: float) -> "HeightGrid":
        return cls(jnp.asarray(heights, jnp.float32), jnp.asarray(origin, jnp.float32), float(resolution))

    @property
    def shape(self) -> tuple[int, int]:
        return tuple(self.heights.shape)

    @property
    def extent(self) -> jnp.ndarray:
        """[2] world (x, y) of the last vertex."""
        ny, nx = self.heights.shape
        return self.origin + self.resolution * jnp.array([nx - 1, ny - 1], jnp.float32)


def height_at(grid: HeightGrid, xy_world: jnp.ndarray) -> jnp.ndarray:
    """Bilinear terrain height at world points.

    xy_world: [..., 2] metres. Returns [...] metres. Points outside the grid read the nearest edge value:
    worlds are built with a flat margin far wider than any robot reaches, so clamping never invents
    obstacles.
    """
    ny, nx = grid.heights.shape
    uv = (xy_world - grid.origin) / grid.resolution
    u = jnp.clip(uv[..., 0], 0.0, nx - 1.000001)
    v = jnp.clip(uv[..., 1], 0.0, ny - 1.000001)
    j0 = jnp.floor(u).astype(jnp.int32)
    i0 = jnp.floor(v).astype(jnp.int32)
    fu = u - j0
    fv = v - i0
    # One gather of the four corners from the flattened grid: XLA fuses each gather with its index
    # arithmetic, so four gathers would compute the indices four times (the trot's footholds read
    # hundreds of points per robot and tick; this halves their cost).
    corner = i0 * nx + j0
    h00, h01, h10, h11 = jnp.moveaxis(
        grid.heights.reshape(-1)[jnp.stack([corner, corner + 1, corner + nx, corner + nx + 1], axis=-1)], -1, 0)
    return (h00 * (1 - fu) + h01 * fu) * (1 - fv) + (h10 * (1 - fu) + h11 * fu) * fv


@struct.dataclass
class World:
    """A generated world: its height grid and where robots may spawn (host-side, numpy).

    heights: [ny, nx] float32 metres (row = y, column = x, as in HeightGrid).
    traversable: [ny, nx] bool, cells where a robot may be spawned (flat enough, clear of obstacles,
        far enough from the world's edge).
    """

    name: str = struct.field(pytree_node=False)
    seed: int = struct.field(pytree_node=False)
    heights: np.ndarray = struct.field(pytree_node=False)
    traversable: np.ndarray = struct.field(pytree_node=False)
    origin: tuple[float, float] = struct.field(pytree_node=False)
    resolution: float = struct.field(pytree_node=False)

    @classmethod
    def from_heights(cls, heights, resolution: float, origin=None, name="custom", seed=0, traversable=None):
        """A world from a height array; origin defaults to centring the grid on (0, 0)."""
        heights = np.asarray(heights, np.float32)
        ny, nx = heights.shape
        if origin is None:
            origin = (-(nx - 1) * resolution / 2, -(ny - 1) * resolution / 2)
        if traversable is None:
            traversable = np.ones_like(heights, bool)
        return cls(name, int(seed), heights, np.asarray(traversable, bool),
                   (float(origin[0]), float(origin[1])), float(resolution))

    def grid(self) -> HeightGrid:
        return HeightGrid.from_numpy(self.heights, self.origin, self.resolution)

    @property
    def size(self) -> tuple[float, float]:
        """World extent (x, y) in metres."""
        ny, nx = self.heights.shape
        return ((nx - 1) * self.resolution, (ny - 1) * self.resolution)
