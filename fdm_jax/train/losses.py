"""FDM loss (paper, FDM Loss; weights from docs/reference.md, Loss and training).

L = 2.0 * BCE(per-step failure) + 1.7 * sum_t MSE(x, y) + 1.7 * sum_t MSE(sin, cos) + 1.0 * stop loss,
where the stop loss is the pose MSE restricted to steps whose true label is failure (labels are frozen from
the first failure onward, so it pulls the prediction to stand still where the robot failed).
Every term takes per-sample weights so padded evaluation batches count only their real samples.
"""

import dataclasses

import jax.numpy as jnp
import optax

from fdm_jax.models.fdm import FDMOutputs


@dataclasses.dataclass(frozen=True)
class FDMLossConfig:
    failure_weight: float = 2.0
    position_weight: float = 1.7
    heading_weight: float = 1.7
    stop_weight: float = 1.0


def _weighted_mean(values: jnp.ndarray, weights: jnp.ndarray) -> jnp.ndarray:
    """Mean of values [N, T] with weights [N, T]; 0 where the weights sum to 0."""
    return jnp.sum(values * weights) / jnp.maximum(jnp.sum(weights), 1e-9)


def fdm_loss(
    outputs: FDMOutputs,
    future_pose: jnp.ndarray,
    future_failure: jnp.ndarray,
    cfg: FDMLossConfig,
    sample_weight: jnp.ndarray | None = None,
) -> tuple[jnp.ndarray, dict]:
    """Weighted FDM loss.

    Args:
      outputs: model outputs; pose [N, T, 4], failure_logit [N, T].
      future_pose: [N, T, 4] true (x, y, sin, cos), base frame at t0, frozen after the first failure.
      future_failure: [N, T] bool, frozen after the first failure.
      cfg: term weights.
      sample_weight: [N] (1 for real samples, 0 for padding); all ones if None.

    Returns:
      (scalar loss, dict of the unweighted terms).
    """
    horizon = future_failure.shape[1]
    if sample_weight is None:
        sample_weight = jnp.ones(future_failure.shape[:1])
    step_weight = jnp.broadcast_to(sample_weight[:, None], future_failure.shape).astype(jnp.float32)
    failed = future_failure.astype(jnp.float32)
    squared = jnp.square(outputs.pose - future_pose)

    terms = {
        "failure": _weighted_mean(optax.sigmoid_binary_cross_entropy(outputs.failure_logit, failed), step_weight),
        # "sum over steps of the per-step MSE" = horizon * the mean over (sample, step).
        "position": horizon * _weighted_mean(jnp.mean(squared[..., :2], axis=-1), step_weight),
        "heading": horizon * _weighted_mean(jnp.mean(squared[..., 2:], axis=-1), step_weight),
        "stop": _weighted_mean(jnp.mean(squared, axis=-1), step_weight * failed),
    }
    loss = (
        cfg.failure_weight * terms["failure"]
        + cfg.position_weight * terms["position"]
        + cfg.heading_weight * terms["heading"]
        + cfg.stop_weight * terms["stop"]
    )
    return loss, terms
