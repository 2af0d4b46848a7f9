"""Fixtures shared by several test files, and the runtime settings every test runs under."""

import numpy as np
import pytest

import fdm_jax

# Before any test computes: the XLA:CPU scheduler setting MJX needs, and the compilation cache that keeps
# the suite fast on a second run (`fdm_jax.configure_runtime`).
fdm_jax.configure_runtime()

# Files of a minute or more (their module fixtures run a pipeline, a PPO training, a subprocess with two
# devices), longest first. `make test` gives each file to one worker (--dist loadfile) in collection order,
# so these start first and the short files fill in beside them, instead of one worker ending the run alone.
LONG_FILES = ("test_pipeline.py", "test_parallel.py", "test_policy_training.py", "test_experiments.py",
              "test_signals.py", "test_train.py")


def pytest_collection_modifyitems(items):
    def rank(item):
        name = item.path.name
        return LONG_FILES.index(name) if name in LONG_FILES else len(LONG_FILES)
    items.sort(key=rank)  # stable: the order within a file and among the other files is kept


@pytest.fixture(scope="session")
def small_fdm_run(tmp_path_factory):
    """A one-epoch FDM run (SMALL_FDM_CONFIG) on 32 synthetic windows: its run directory."""
    from fdm_jax.train.losses import FDMLossConfig
    from fdm_jax.train.synthetic import SMALL_FDM_CONFIG, half_command_windows
    from fdm_jax.train.trainer import TrainConfig, fit

    out = tmp_path_factory.mktemp("small_fdm") / "run"
    data = half_command_windows(32, seed=0)
    fit("fdm", SMALL_FDM_CONFIG, FDMLossConfig(), TrainConfig(epochs=1, batch_size=16, progress=False),
        data, np.arange(24), data, np.arange(24, 32), out)
    return out
