"""Fixtures shared by several test files, and the runtime settings every test runs under."""

import numpy as np
import pytest

import fdm_jax

# Before any test computes: the XLA:CPU scheduler setting MJX needs, and the compilation cache that keeps
# the suite fast on a second run (`fdm_jax.configure_runtime`).
fdm_jax.configure_runtime()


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
