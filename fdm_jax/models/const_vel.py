"""Constant-velocity baseline: the robot is assumed to track its commands perfectly and never to fail."""

import dataclasses

import jax.numpy as jnp
import numpy as np

from fdm_jax.geometry import integrate_velocities
from fdm_jax.models.integrate import PREDICTION_DT_S


@dataclasses.dataclass(frozen=True)
class ConstantVelocityModel:
    """The FDM's integration with zero correction; same `predict` interface as a trained model."""

    dt_s: float = PREDICTION_DT_S
    num_params: int = 0

    def predict(self, windows: dict) -> tuple[np.ndarray, np.ndarray]:
        """windows: dict with `commands` [N, T, 3]; returns (future_pose [N, T, 4], failure_prob [N, T] = 0)."""
        commands = jnp.asarray(windows["commands"], jnp.float32)
        pose = integrate_velocities(commands, self.dt_s)
        return np.asarray(pose), np.zeros(commands.shape[:-1], np.float32)
