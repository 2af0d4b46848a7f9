"""Input statistics of the training data (proprio mean/std, energy range), computed once before training."""

import jax.numpy as jnp
import numpy as np

from fdm_jax.models.fdm import ENERGY_CHANNEL, FDMNormalizer
from fdm_jax.train.loader import iterate_chunks


def fit_fdm_normalizer(dataset, indices: np.ndarray, chunk: int = 4096) -> FDMNormalizer:
    """Mean and standard deviation of `history_proprio` over all given windows and history steps, and the
    range of the raw energy channel, accumulated in float64 chunk by chunk.

    Args:
      dataset: `len`, `dataset[int array] -> dict` with `history_proprio` [n, H, P], `history_state` [n, H, 5].
      indices: [M] windows to use (the training split).
    """
    if len(indices) == 0:
        raise ValueError("cannot compute normalisation statistics from an empty training set")
    total, total_sq, count = 0.0, 0.0, 0
    energy_min, energy_max = np.inf, -np.inf
    for batch in iterate_chunks(dataset, indices, chunk):
        proprio = np.asarray(batch["history_proprio"], np.float64).reshape(-1, batch["history_proprio"].shape[-1])
        total = total + proprio.sum(axis=0)
        total_sq = total_sq + np.square(proprio).sum(axis=0)
        count += proprio.shape[0]
        energy = np.asarray(batch["history_state"][..., ENERGY_CHANNEL])
        energy_min = min(energy_min, float(energy.min()))
        energy_max = max(energy_max, float(energy.max()))
    mean = total / count
    std = np.sqrt(np.maximum(total_sq / count - np.square(mean), 0.0))
    if not (np.all(np.isfinite(mean)) and np.isfinite(energy_min) and np.isfinite(energy_max)):
        raise ValueError("the training data contain NaN or inf in history_proprio or the energy channel")
    return FDMNormalizer(
        proprio_mean=jnp.asarray(mean, jnp.float32),
        proprio_std=jnp.asarray(std, jnp.float32),
        energy_min=jnp.asarray(energy_min, jnp.float32),
        energy_max=jnp.asarray(energy_max, jnp.float32),
    )
