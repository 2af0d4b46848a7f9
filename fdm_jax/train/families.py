"""Model families the trainer knows: how to build, initialise, apply, score and read out each.

The trainer, checkpoints and `load_model` see a model only through a `ModelFamily`, so another family
(the Kim et al. baseline) plugs in with its own module, loss and training defaults via `register_family`.
Variables are flax variable dicts: {"params": ...} plus any state collections (e.g. "batch_stats") that
`apply_train` returns updated.
"""

import dataclasses
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from fdm_jax.models import fdm as fdm_lib
from fdm_jax.models import kim as kim_lib
from fdm_jax.train.augment import augment_batch
from fdm_jax.train.losses import FDMLossConfig, fdm_loss
from fdm_jax.train.normalize import fit_fdm_normalizer


@dataclasses.dataclass(frozen=True)
class ModelFamily:
    """What the trainer needs of a model family.

    build(config, input_shapes) -> flax module; input_shapes: {field: per-window shape}.
    init(module, key, windows) -> variables.
    apply_train(module, variables, windows, key) -> (outputs, updated state collections, possibly {}).
    apply_eval(module, variables, windows) -> outputs.
    loss(outputs, future_pose, future_failure, loss_config, sample_weight) -> (scalar, terms dict).
    predict(outputs) -> (future_pose [N, T, 4], failure_prob [N, T]).
    fit_normalizer(dataset, indices) -> pytree of input statistics; normalize(windows, stats) -> windows.
    normalizer_template(input_shapes) -> a pytree of that structure (to restore checkpoints into).
    augment(key, windows, AugmentConfig) -> windows, on raw windows, or None for no augmentation.
    """

    name: str
    config_type: type
    loss_config_type: type
    input_fields: tuple[str, ...]
    build: Callable[[Any, dict], Any]
    init: Callable
    apply_train: Callable
    apply_eval: Callable
    loss: Callable
    predict: Callable
    fit_normalizer: Callable
    normalize: Callable
    normalizer_template: Callable
    augment: Callable | None
    default_learning_rate: float
    default_batch_size: int


_FAMILIES: dict[str, ModelFamily] = {}


def register_family(family: ModelFamily) -> None:
    _FAMILIES[family.name] = family


def get_family(name: str) -> ModelFamily:
    if name not in _FAMILIES:
        raise ValueError(f"unknown model family {name!r}; known: {sorted(_FAMILIES)}")
    return _FAMILIES[name]


def _fdm_inputs(windows: dict) -> dict:
    missing = [name for name in fdm_lib.INPUT_FIELDS if name not in windows]
    if missing:
        raise ValueError(f"windows lack {missing}: the FDM needs {list(fdm_lib.INPUT_FIELDS)}")
    return {name: jnp.asarray(windows[name], jnp.float32) for name in fdm_lib.INPUT_FIELDS}


def _fdm_normalize(windows: dict, stats: fdm_lib.FDMNormalizer) -> dict:
    state, proprio = fdm_lib.normalize_history(
        jnp.asarray(windows["history_state"], jnp.float32), jnp.asarray(windows["history_proprio"], jnp.float32), stats
    )
    return {**windows, "history_state": state, "history_proprio": proprio}


def _fdm_apply_train(module, variables, windows, key):
    return module.apply(variables, **_fdm_inputs(windows), train=True, rngs={"dropout": key}), {}


def _fdm_predict(outputs: fdm_lib.FDMOutputs):
    return outputs.pose, jax.nn.sigmoid(outputs.failure_logit)


FDM_FAMILY = ModelFamily(
    name="fdm",
    config_type=fdm_lib.FDMConfig,
    loss_config_type=FDMLossConfig,
    input_fields=fdm_lib.INPUT_FIELDS,
    build=lambda config, shapes: fdm_lib.FDM(config, fdm_lib.InputSpec.from_shapes(shapes)),
    init=lambda module, key, windows: dict(module.init(key, **_fdm_inputs(windows))),
    apply_train=_fdm_apply_train,
    apply_eval=lambda module, variables, windows: module.apply(variables, **_fdm_inputs(windows), train=False),
    loss=fdm_loss,
    predict=_fdm_predict,
    fit_normalizer=fit_fdm_normalizer,
    normalize=_fdm_normalize,
    normalizer_template=lambda shapes: fdm_lib.FDMNormalizer.identity(int(shapes["history_proprio"][-1])),
    augment=augment_batch,
    default_learning_rate=3e-3,
    default_batch_size=2048,
)
register_family(FDM_FAMILY)

# Kim et al. (2022): lidar + history MLP setting an LSTM's cell state; its own loss and Adam 3e-4, batch 512.
# No augmentation: the paper's noise model is defined on our inputs (proprioception, height scan).
KIM_FAMILY = ModelFamily(
    name="kim",
    config_type=kim_lib.KimConfig,
    loss_config_type=kim_lib.KimLossConfig,
    input_fields=kim_lib.INPUT_FIELDS,
    build=kim_lib.build,
    init=kim_lib.init_variables,
    apply_train=kim_lib.apply_train,
    apply_eval=kim_lib.apply_eval,
    loss=kim_lib.kim_loss,
    predict=kim_lib.predictions,
    fit_normalizer=kim_lib.fit_normalizer,
    normalize=kim_lib.normalize,
    normalizer_template=kim_lib.normalizer_template,
    augment=None,
    default_learning_rate=kim_lib.KimTrainDefaults.learning_rate,
    default_batch_size=kim_lib.KimTrainDefaults.batch_size,
)
register_family(KIM_FAMILY)


def window_shapes(windows: dict, fields: tuple[str, ...]) -> dict[str, tuple[int, ...]]:
    """Per-window shapes {field: shape without the leading batch axis} of the given fields."""
    missing = [name for name in fields if name not in windows]
    if missing:
        raise ValueError(f"windows lack fields {missing}; the model reads {list(fields)}")
    return {name: tuple(int(s) for s in np.shape(windows[name])[1:]) for name in fields}


def check_window_shapes(windows: dict, expected: dict, what: str) -> None:
    """Raises ValueError naming the first field whose per-window shape differs from `expected`."""
    got = window_shapes(windows, tuple(expected))
    for name, shape in expected.items():
        if tuple(shape) != got[name]:
            raise ValueError(
                f"{name} has per-window shape {got[name]}, but {what} expects {tuple(shape)}; "
                "use data of the platform and sensor sizes the model was trained on"
            )
