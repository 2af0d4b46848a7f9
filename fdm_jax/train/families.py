"""Model families as training sees them: each inference family plus its loss, normaliser and augmentation.

The trainer sees a model only through a `TrainingFamily`, so another family (the Kim et al. baseline)
plugs in with its own module, loss and training defaults via `register_training`.
"""

import dataclasses
from collections.abc import Callable

from fdm_jax.models import kim as kim_lib
from fdm_jax.models.families import FDM_FAMILY, KIM_FAMILY, ModelFamily, fdm_inputs
from fdm_jax.train.augment import augment_batch
from fdm_jax.train.losses import FDMLossConfig, fdm_loss
from fdm_jax.train.normalize import fit_fdm_normalizer


@dataclasses.dataclass(frozen=True)
class TrainingFamily:
    """What the trainer needs of a model family beyond inference (`model`).

    apply_train(module, variables, windows, key) -> (outputs, updated state collections, possibly {}).
    loss(outputs, future_pose, future_failure, loss_config, sample_weight) -> (scalar, terms dict).
    fit_normalizer(dataset, indices) -> pytree of input statistics (`model.normalize` applies it).
    augment(key, windows, AugmentConfig) -> windows, on raw windows, or None for no augmentation.
    """

    model: ModelFamily
    loss_config_type: type
    apply_train: Callable
    loss: Callable
    fit_normalizer: Callable
    augment: Callable | None
    default_learning_rate: float
    default_batch_size: int

    @property
    def name(self) -> str:
        return self.model.name


_TRAINING: dict[str, TrainingFamily] = {}


def register_training(family: TrainingFamily) -> None:
    _TRAINING[family.name] = family


def get_training_family(name: str) -> TrainingFamily:
    if name not in _TRAINING:
        raise ValueError(f"unknown model family {name!r}; trainable: {sorted(_TRAINING)}")
    return _TRAINING[name]


def _fdm_apply_train(module, variables, windows, key):
    return module.apply(variables, **fdm_inputs(windows), train=True, rngs={"dropout": key}), {}


register_training(TrainingFamily(
    model=FDM_FAMILY,
    loss_config_type=FDMLossConfig,
    apply_train=_fdm_apply_train,
    loss=fdm_loss,
    fit_normalizer=fit_fdm_normalizer,
    augment=augment_batch,
    default_learning_rate=3e-3,
    default_batch_size=2048,
))

# Kim et al.: its own loss and Adam 3e-4, batch 512. No augmentation: the paper's noise model is defined
# on our inputs (proprioception, height scan).
register_training(TrainingFamily(
    model=KIM_FAMILY,
    loss_config_type=kim_lib.KimLossConfig,
    apply_train=kim_lib.apply_train,
    loss=kim_lib.kim_loss,
    fit_normalizer=kim_lib.fit_normalizer,
    augment=None,
    default_learning_rate=kim_lib.KimTrainDefaults.learning_rate,
    default_batch_size=kim_lib.KimTrainDefaults.batch_size,
))

TRAINABLE = tuple(_TRAINING)  # the families registered above: the command line's choices of `train --model`
