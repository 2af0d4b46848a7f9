"""Model families as inference sees them: how to build, initialise, apply and read out each model.

Loading a run (`fdm_jax.models.runs`), evaluation and planning see a model only through a `ModelFamily`;
training adds its loss, normaliser fitting and augmentation per family (`fdm_jax.train.families`).
Variables are flax variable dicts: {"params": ...} plus any state collections (e.g. "batch_stats").
"""

import dataclasses
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from fdm_jax.models import fdm as fdm_lib
from fdm_jax.models import kim as kim_lib


@dataclasses.dataclass(frozen=True)
class ModelFamily:
    """What inference needs of a model family.

    build(config, input_shapes) -> flax module; input_shapes: {field: per-window shape}.
    init(module, key, windows) -> variables.
    apply_eval(module, variables, windows) -> outputs.
    predict(outputs) -> (future_pose [N, T, 4], failure_prob [N, T]).
    normalize(windows, stats) -> windows; normalizer_template(input_shapes) -> a pytree of the statistics'
    structure (to restore checkpoints into).
    """

    name: str
    config_type: type
    input_fields: tuple[str, ...]
    build: Callable[[Any, dict], Any]
    init: Callable
    apply_eval: Callable
    predict: Callable
    normalize: Callable
    normalizer_template: Callable


_FAMILIES: dict[str, ModelFamily] = {}


def register_family(family: ModelFamily) -> None:
    _FAMILIES[family.name] = family


def get_family(name: str) -> ModelFamily:
    if name not in _FAMILIES:
        raise ValueError(f"unknown model family {name!r}; known: {sorted(_FAMILIES)}")
    return _FAMILIES[name]


def fdm_inputs(windows: dict) -> dict:
    """The FDM's input fields of `windows` as float32 arrays; raises naming any missing field."""
    missing = [name for name in fdm_lib.INPUT_FIELDS if name not in windows]
    if missing:
        raise ValueError(f"windows lack {missing}: the FDM needs {list(fdm_lib.INPUT_FIELDS)}")
    return {name: jnp.asarray(windows[name], jnp.float32) for name in fdm_lib.INPUT_FIELDS}


def _fdm_normalize(windows: dict, stats: fdm_lib.FDMNormalizer) -> dict:
    state, proprio = fdm_lib.normalize_history(
        jnp.asarray(windows["history_state"], jnp.float32), jnp.asarray(windows["history_proprio"], jnp.float32), stats
    )
    return {**windows, "history_state": state, "history_proprio": proprio}


def _fdm_predict(outputs: fdm_lib.FDMOutputs):
    return outputs.pose, jax.nn.sigmoid(outputs.failure_logit)


FDM_FAMILY = ModelFamily(
    name="fdm",
    config_type=fdm_lib.FDMConfig,
    input_fields=fdm_lib.INPUT_FIELDS,
    build=lambda config, shapes: fdm_lib.FDM(config, fdm_lib.InputSpec.from_shapes(shapes)),
    init=lambda module, key, windows: dict(module.init(key, **fdm_inputs(windows))),
    apply_eval=lambda module, variables, windows: module.apply(variables, **fdm_inputs(windows), train=False),
    predict=_fdm_predict,
    normalize=_fdm_normalize,
    normalizer_template=lambda shapes: fdm_lib.FDMNormalizer.identity(int(shapes["history_proprio"][-1])),
)
register_family(FDM_FAMILY)

# Kim et al. (2022): lidar + history MLP setting an LSTM's cell state.
KIM_FAMILY = ModelFamily(
    name="kim",
    config_type=kim_lib.KimConfig,
    input_fields=kim_lib.INPUT_FIELDS,
    build=kim_lib.build,
    init=kim_lib.init_variables,
    apply_eval=kim_lib.apply_eval,
    predict=kim_lib.predictions,
    normalize=kim_lib.normalize,
    normalizer_template=kim_lib.normalizer_template,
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
