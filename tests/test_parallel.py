"""Data parallelism (`fdm_jax.parallel`): training and MJX collection split over two devices equal one device,
a run trained on two resumes on one, two processes on loopback take the one-process step, and collections
split into parts read back as the unsplit one."""

import importlib.util
import os
import pathlib
import socket
import subprocess
import sys

import numpy as np
import pytest

from fdm_jax import parallel

HERE = pathlib.Path(__file__).parent / "multidevice"


def _python_env(**extra) -> dict:
    env = {k: v for k, v in os.environ.items() if not k.startswith(("JAX_", "SLURM_"))}
    return {**env, **extra}


@pytest.fixture(scope="module")
def two_device_runs(tmp_path_factory):
    """Runs tests/multidevice/sharded_checks.py in a process with two CPU devices; its run directories."""
    out = tmp_path_factory.mktemp("sharded")
    done = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-p", "no:xdist",
                           str(HERE / "sharded_checks.py")], env=_python_env(FDM_SHARDED_OUT=str(out)),
                          capture_output=True, text=True, timeout=1200)
    assert done.returncode == 0, done.stdout[-6000:] + done.stderr[-3000:]
    return out


def test_the_two_device_checks_pass(two_device_runs):
    assert (two_device_runs / "two_devices" / "run.json").exists()


def test_a_run_trained_on_two_devices_resumes_on_one(two_device_runs):
    from fdm_jax.train.losses import FDMLossConfig
    from fdm_jax.train.synthetic import SMALL_FDM_CONFIG, half_command_windows
    from fdm_jax.train.trainer import TrainConfig, fit

    data = half_command_windows(48, seed=0)
    summary = fit("fdm", SMALL_FDM_CONFIG, FDMLossConfig(), TrainConfig(epochs=2, batch_size=16, eval_batch_size=10,
                                                                          progress=False),
                  data, np.arange(32), data, np.arange(32, 48), two_device_runs / "two_devices", resume=True)
    assert summary["epochs"] == 2 and np.isfinite(summary["last"]["val_loss"])


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_two_processes_take_the_one_process_step(tmp_path):
    script = str(HERE / "process_step.py")
    address = f"127.0.0.1:{_free_port()}"
    workers = [subprocess.Popen([sys.executable, script, str(tmp_path / "two.npz")], stdout=subprocess.PIPE,
                                stderr=subprocess.STDOUT, text=True,
                                env=_python_env(JAX_COORDINATOR_ADDRESS=address, JAX_NUM_PROCESSES="2",
                                                JAX_PROCESS_ID=str(k)))
               for k in range(2)]
    spec = importlib.util.spec_from_file_location("process_step", script)
    process_step = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(process_step)
    one = process_step.sharded_step()  # this process: one device
    for worker in workers:
        output, _ = worker.communicate(timeout=600)
        assert worker.returncode == 0, output[-3000:]
    two = np.load(tmp_path / "two.npz")
    assert (one["devices"], int(two["devices"]), int(two["processes"])) == (1, 2, 2)
    assert float(two["loss"]) == pytest.approx(one["loss"], rel=1e-6)
    for name, value in one.items():
        if name.startswith("["):
            np.testing.assert_allclose(two[name], value, rtol=1e-5, atol=1e-6, err_msg=name)


def test_a_partial_multi_process_environment_is_refused():
    with pytest.raises(ValueError, match="JAX_NUM_PROCESSES, JAX_PROCESS_ID not set"):
        parallel.initialize_distributed({"JAX_COORDINATOR_ADDRESS": "127.0.0.1:1234"})
    assert parallel.initialize_distributed({}) is False
    assert parallel.initialize_distributed({"SLURM_NTASKS": "1"}) is False


def test_more_devices_than_there_are_is_refused():
    with pytest.raises(ValueError, match="--devices 64: this run sees"):
        parallel.device_mesh(64)
