"""One sharded FDM train step in one process of a multi-process run (tests/test_parallel.py starts two):
`python process_step.py OUT.npz` with JAX_COORDINATOR_ADDRESS, JAX_NUM_PROCESSES and JAX_PROCESS_ID set, or
none of them for the one-process reference. Writes the updated weights and the step's loss."""

import sys

from fdm_jax import parallel

joined = parallel.initialize_distributed()

import jax  # noqa: E402
import numpy as np  # noqa: E402

from fdm_jax.train.families import get_training_family  # noqa: E402
from fdm_jax.train.losses import FDMLossConfig  # noqa: E402
from fdm_jax.train.optim import OptimConfig, make_optimizer, make_plateau  # noqa: E402
from fdm_jax.train.synthetic import SMALL_FDM_CONFIG, half_command_windows  # noqa: E402
from fdm_jax.train.trainer import LABEL_FIELDS, initial_state, make_train_step  # noqa: E402

BATCH = 8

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
if parallel.is_main_process():
    np.savez(sys.argv[1], loss=float(metrics["loss"]), devices=mesh.size, processes=jax.process_count(), **weights)
