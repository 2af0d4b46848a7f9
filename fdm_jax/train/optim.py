"""Optimiser: Adam with L2 (authors' code) or decoupled (paper: AdamW) weight decay, gradient-norm clipping,
and either a reduce-on-plateau scale stepped once per epoch with the validation loss (authors' code,
docs/reference.md) or a cosine decay over the run's steps (the paper only says "a scheduler")."""

import dataclasses
from typing import Literal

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
    # "plateau": the rate drops on validation plateaus (it stays put while the validation loss is noisy but
    # falling). "cosine": it decays from learning_rate to min_learning_rate over the run's steps, which a
    # run then needs to know in advance (one fixed number of epochs, not rounds that extend it).
    schedule: Literal["plateau", "cosine"] = "plateau"

    def __post_init__(self):
        if not 0.0 <= self.min_learning_rate <= self.learning_rate:
            raise ValueError(f"learning rate {self.learning_rate:g} lies below the schedule's floor "
                             f"{self.min_learning_rate:g}, where the rate would rise: give a rate of at least "
                             "the floor")


def learning_rate(cfg: OptimConfig, total_steps: int | None) -> optax.ScalarOrSchedule:
    """Adam's rate: the constant one (the plateau scale is applied by the train step) or the cosine decay
    over `total_steps` updates."""
    if cfg.schedule == "plateau":
        return cfg.learning_rate
    if cfg.schedule == "cosine":
        if total_steps is None or total_steps < 1:
            raise ValueError(f"the cosine schedule needs the run's number of steps, got {total_steps!r}")
        return optax.cosine_decay_schedule(cfg.learning_rate, total_steps,
                                           alpha=cfg.min_learning_rate / cfg.learning_rate)
    raise ValueError(f"unknown learning-rate schedule {cfg.schedule!r}: use 'plateau' or 'cosine'")


def make_optimizer(cfg: OptimConfig, total_steps: int | None = None) -> optax.GradientTransformation:
    """Clip, then Adam (with L2 or decoupled decay) at `learning_rate(cfg, total_steps)`."""
    clip = optax.clip_by_global_norm(cfg.clip_norm)
    rate = learning_rate(cfg, total_steps)
    if cfg.decoupled_weight_decay:
        return optax.chain(clip, optax.adamw(rate, weight_decay=cfg.weight_decay))
    return optax.chain(clip, optax.add_decayed_weights(cfg.weight_decay), optax.adam(rate))


def current_learning_rate(cfg: OptimConfig, total_steps: int | None, step: int, plateau_state) -> float:
    """The rate the next update uses, after `step` updates (for the log)."""
    rate = learning_rate(cfg, total_steps)
    base = rate(step) if callable(rate) else rate
    return float(base) * float(plateau_state.scale)


def make_plateau(cfg: OptimConfig) -> optax.GradientTransformationExtraArgs:
    """Reduce-on-plateau on the validation loss; its `scale` multiplies the updates (for Adam, the rate)."""
    return optax.contrib.reduce_on_plateau(
        factor=cfg.plateau_factor,
        patience=cfg.plateau_patience,
        min_scale=cfg.min_learning_rate / cfg.learning_rate,
    )


def step_plateau(cfg: OptimConfig, plateau: optax.GradientTransformationExtraArgs, state, params,
                 validation_loss: float):
    """Feeds one epoch's validation loss to the plateau schedule; returns its new state (unchanged, at scale
    1, under the cosine schedule)."""
    if cfg.schedule != "plateau":
        return state
    zeros = jax.tree_util.tree_map(lambda p: p * 0, params)
    _, state = plateau.update(zeros, state, params, value=validation_loss)
    return state
