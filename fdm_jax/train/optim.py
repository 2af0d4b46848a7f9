"""Optimiser: Adam with L2 (authors' code) or decoupled (paper: AdamW) weight decay, gradient-norm clipping,
and a reduce-on-plateau scale stepped once per epoch with the validation loss (docs/reference.md)."""

import dataclasses

import jax
import optax


@dataclasses.dataclass(frozen=True)
class OptimConfig:
    learning_rate: float = 3e-3
    weight_decay: float = 1e-4
    decoupled_weight_decay: bool = False  # False: L2 added to the gradient (authors' code); True: AdamW
    clip_norm: float = 2.0
    plateau_factor: float = 0.5
    plateau_patience: int = 5  # epochs without improvement of the validation loss
    min_learning_rate: float = 1e-6


def make_optimizer(cfg: OptimConfig) -> optax.GradientTransformation:
    """Clip, then Adam (with L2 or decoupled decay); the plateau scale is applied by the train step."""
    clip = optax.clip_by_global_norm(cfg.clip_norm)
    if cfg.decoupled_weight_decay:
        return optax.chain(clip, optax.adamw(cfg.learning_rate, weight_decay=cfg.weight_decay))
    return optax.chain(clip, optax.add_decayed_weights(cfg.weight_decay), optax.adam(cfg.learning_rate))


def make_plateau(cfg: OptimConfig) -> optax.GradientTransformationExtraArgs:
    """Reduce-on-plateau on the validation loss; its `scale` multiplies the updates (for Adam, the rate)."""
    return optax.contrib.reduce_on_plateau(
        factor=cfg.plateau_factor,
        patience=cfg.plateau_patience,
        min_scale=cfg.min_learning_rate / cfg.learning_rate,
    )


def step_plateau(plateau: optax.GradientTransformationExtraArgs, state, params, validation_loss: float):
    """Feeds one epoch's validation loss to the plateau schedule; returns its new state."""
    zeros = jax.tree_util.tree_map(lambda p: p * 0, params)
    _, state = plateau.update(zeros, state, params, value=validation_loss)
    return state
