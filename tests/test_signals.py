"""Real signals to real processes: a collection stopped by SIGINT and a training stopped by SIGTERM
continue with --resume to exactly what an uninterrupted run gives."""

import json
import os
import pathlib
import signal
import subprocess
import sys
import time

import jax
import numpy as np
import pytest

from fdm_jax.data import open_dataset, storage
from fdm_jax.models.runs import load_model

ROOT = pathlib.Path(__file__).resolve().parents[1]
COLLECT = ["collect", "--platform", "quadruped_scripted", "--world", "plane", "--envs", "16", "--batch-envs", "2",
           "--seconds", "6", "--backend", "mujoco", "--no-progress"]


def cli(*args) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "fdm_jax", *map(str, args)], cwd=ROOT, capture_output=True,
                          text=True, timeout=600)


def stop_when(args, ready, sig) -> subprocess.CompletedProcess:
    """Starts the CLI with args, sends `sig` once ready() holds, and waits for it to end."""
    # A shell starts background jobs with SIGINT ignored, and Python then installs no KeyboardInterrupt
    # handler: the child gets the default disposition back, as a process started from a terminal has.
    process = subprocess.Popen([sys.executable, "-m", "fdm_jax", *map(str, args)], cwd=ROOT,
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                               preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    deadline = time.monotonic() + 300
    while not ready() and process.poll() is None and time.monotonic() < deadline:
        time.sleep(0.05)
    assert process.poll() is None, "the process ended before it could be stopped"
    os.kill(process.pid, sig)
    out, err = process.communicate(timeout=120)
    return subprocess.CompletedProcess(args, process.returncode, out, err)


def flat(tree) -> np.ndarray:
    return np.concatenate([np.ravel(np.asarray(leaf)) for leaf in jax.tree_util.tree_leaves(tree)])


def _batches_done(out: pathlib.Path) -> int:
    try:
        return json.loads((out / storage.PROGRESS_NAME).read_text())["batches_done"]
    except (FileNotFoundError, json.JSONDecodeError, KeyError):
        return 0


@pytest.fixture(scope="module")
def tmp(tmp_path_factory):
    return tmp_path_factory.mktemp("signals")


def test_sigint_stops_a_collection_and_resume_gives_the_uninterrupted_windows(tmp):
    tmp_path = tmp
    stopped = stop_when(COLLECT + ["--out", tmp_path / "stopped"], lambda: _batches_done(tmp_path / "stopped") >= 1,
                        signal.SIGINT)
    assert stopped.returncode == 130 and "interrupted" in stopped.stderr and "Traceback" not in stopped.stderr
    assert not (tmp_path / "stopped" / storage.METADATA_NAME).exists()
    assert cli(*COLLECT, "--out", tmp_path / "stopped", "--resume").returncode == 0
    assert cli(*COLLECT, "--out", tmp_path / "straight").returncode == 0
    a, b = open_dataset(tmp_path / "stopped", verify=True), open_dataset(tmp_path / "straight")
    assert len(a) == len(b) > 0
    every = np.arange(len(a))
    for name, values in b[every].items():
        np.testing.assert_array_equal(a[every][name], values, err_msg=name)


def test_sigterm_stops_a_training_and_resume_gives_the_uninterrupted_weights(tmp, tmp_path):
    if not (tmp / "straight" / storage.METADATA_NAME).exists():
        assert cli(*COLLECT, "--out", tmp / "straight").returncode == 0
    train = ["train", "--data", tmp / "straight", "--epochs", "2", "--batch-size", "8", "--no-progress"]
    log = tmp_path / "stopped" / "metrics.jsonl"
    stopped = stop_when(train + ["--out", tmp_path / "stopped"], lambda: log.exists() and log.read_text().strip(),
                        signal.SIGTERM)
    assert stopped.returncode == -signal.SIGTERM
    resumed = cli(*train, "--out", tmp_path / "stopped", "--resume")
    assert resumed.returncode == 0, resumed.stderr[-2000:]
    assert cli(*train, "--out", tmp_path / "straight").returncode == 0
    a, b = load_model(tmp_path / "stopped", "last").variables, load_model(tmp_path / "straight", "last").variables
    np.testing.assert_allclose(flat(a), flat(b), rtol=1e-5, atol=1e-6)
    epochs = [json.loads(line)["epoch"] for line in log.read_text().splitlines()]
    assert epochs == [1, 2]


def test_an_interrupt_dropped_inside_a_gc_callback_is_delivered_again():
    from types import SimpleNamespace

    from fdm_jax.__main__ import redeliver_interrupts

    seen = []
    redeliver_interrupts(SimpleNamespace(exc_value=ValueError("x")), default=seen.append)
    assert len(seen) == 1  # other unraisable exceptions go to the default hook
    # Python's own SIGINT handler, as in a process started from a terminal (a background job ignores SIGINT).
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        with pytest.raises(KeyboardInterrupt):
            redeliver_interrupts(SimpleNamespace(exc_value=KeyboardInterrupt()), default=seen.append)
            for _ in range(100):  # the main thread raises it at its next check
                time.sleep(0.01)
    finally:
        signal.signal(signal.SIGINT, previous)
    assert len(seen) == 1
