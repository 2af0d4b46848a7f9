"""One sharded FDM train step over every device of every process (tests/test_parallel.py runs it in two
processes of one CPU device each, and in its own process for the reference): `python process_step.py OUT.npz`
with JAX_COORDINATOR_ADDRESS, JAX_NUM_PROCESSES and JAX_PROCESS_ID set. The first process writes the updated
weights and the step's loss."""

import sys

import jax
import numpy as np

from fdm_jax import parallel

BATCH = 8


def sharded_step() -> dict:
    """{"loss", "devices", "processes", and every weight by its tree path} after one step."""
    from fdm_jax.train.families import get_training_family
    from fdm_jax.train.losses import FDMLossConfig
    from fdm_jax.train.optim import OptimConfig, make_optimizer, make_plateau
    from fdm_jax.train.synthetic import SMALL_FDM_CONFIG, half_command_windows
    from fdm_jax.train.trainer import LABEL_FIELDS, initial_state, make_train_step

    family = get_training_family("fdm")
    data = half_command_windows(BATCH, seed=0)
    raw = data[np.arange(BATCH)]
    fields = {name: raw[name] for name in family.model.input_fields + LABEL_FIELDS}
    module = family.model.build(SMALL_FDM_CONFIG, {name: raw[name].shape[1:] for name in family.model.input_fields})
    optimizer, plateau = make_optimizer(OptimConfig()), make_plateau(OptimConfig())
    mesh = parallel.device_mesh()
    state = initial_state(family, module, fields, optimizer, plateau, jax.random.key(0))
    state, normalizer = parallel.replicate((state, family.fit_normalizer(data, np.arange(BATCH))), mesh)
    rows = parallel.local_rows(BATCH, mesh)
    batch = parallel.global_batch({name: value[rows] for name, value in fields.items()}, mesh, BATCH)
    step = make_train_step(family, module, FDMLossConfig(), optimizer, None)
    state, metrics = step(state, normalizer, batch, jax.random.key(1))
    weights = {jax.tree_util.keystr(path): np.asarray(leaf)
               for path, leaf in jax.tree_util.tree_leaves_with_path(state.variables["params"])}
    return {"loss": float(metrics["loss"]), "devices": mesh.size, "processes": jax.process_count(), **weights}


if __name__ == "__main__":
    parallel.initialize_distributed()  # before anything computes
    result = sharded_step()
    if parallel.is_main_process():
        np.savez(sys.argv[1], **result)
