"""One MjModel per (platform, world): the robot's MJCF plus the world's height grid as a single hfield.

Many envs share the model; each env has its own data, so robots never touch each other.
"""

from __future__ import annotations

from pathlib import Path

import mujoco
import numpy as np

from fdm_jax.terrain.grid import World

TERRAIN_GEOM = "terrain"
# Depth of the hfield's solid base below its lowest vertex; only needs to exceed any penetration.
_HFIELD_BASE_DEPTH = 1.0
# A flat world still needs a positive elevation range for MuJoCo.
_MIN_ELEVATION_RANGE = 1e-3


def build_model(mjcf_path: str | Path, world: World) -> mujoco.MjModel:
    """Compile the robot MJCF at ``mjcf_path`` with ``world`` as its terrain (`build_spec`)."""
    return build_spec(mjcf_path, world).compile()


def build_spec(mjcf_path: str | Path, world: World) -> mujoco.MjSpec:
    """The robot MJCF at ``mjcf_path`` with ``world`` as its terrain, as an editable spec (its `to_xml()`,
    after a compile, is the scene as one MJCF file with the heights inline).

    The hfield's vertices coincide with the grid's (MuJoCo places nrow x ncol vertices evenly over
    [-size_x, size_x] x [-size_y, size_y], row 0 at -size_y), so physics and the JAX height grid agree
    to float precision.
    """
    spec = mujoco.MjSpec.from_file(str(mjcf_path))
    ny, nx = world.heights.shape
    z_min = float(world.heights.min())
    z_range = max(float(world.heights.max()) - z_min, _MIN_ELEVATION_RANGE)
    half_x = (nx - 1) * world.resolution / 2
    half_y = (ny - 1) * world.resolution / 2
    normalised = ((world.heights - z_min) / z_range).astype(np.float32)
    spec.add_hfield(name=TERRAIN_GEOM, nrow=ny, ncol=nx,
                    size=[half_x, half_y, z_range, _HFIELD_BASE_DEPTH], userdata=normalised.ravel().tolist())
    spec.worldbody.add_geom(
        name=TERRAIN_GEOM,
        type=mujoco.mjtGeom.mjGEOM_HFIELD,
        hfieldname=TERRAIN_GEOM,
        pos=[world.origin[0] + half_x, world.origin[1] + half_y, z_min],
        rgba=[0.55, 0.55, 0.5, 1.0],
    )
    return spec
