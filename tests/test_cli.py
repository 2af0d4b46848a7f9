"""The command line: user errors are one clear message and exit code 2, never a traceback (unless
--debug); the usage names every command; nothing is printed about the optional warp backend."""

import pathlib
import subprocess
import sys

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]


def cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "fdm_jax", *args], cwd=ROOT, capture_output=True, text=True,
                          timeout=300)


@pytest.mark.parametrize("args,phrase", [
    (("collect", "--platform", "quadruped", "--world", "plane", "--out", "{tmp}/d", "--envs", "0"), "--envs must be"),
    (("train", "--data", "{tmp}/nowhere", "--out", "{tmp}/run"), "no collection at"),
    (("eval", "--run", "{tmp}/nowhere", "--test", "{tmp}/t", "--out", "{tmp}/r"), "is not a training run"),
    (("train", "--data", "{tmp}/d", "--out", "{tmp}/run", "--epochs", "0"), "--epochs must be positive, got 0"),
    (("train", "--data", "{tmp}/d", "--out", "{tmp}/run", "--val-fraction", "1.5"), "--val-fraction must lie"),
    (("train", "--data", "{tmp}/d", "--out", "{tmp}/run", "--weight-decay", "nan"), "--weight-decay must be"),
])
def test_a_user_error_is_one_message_and_exit_code_2(tmp_path, args, phrase):
    result = cli(*(a.format(tmp=tmp_path) for a in args))
    assert result.returncode == 2, result.stderr[-2000:]
    assert phrase in result.stderr and "Traceback" not in result.stderr
    assert "warp" not in result.stdout + result.stderr
    debug = cli("--debug", *(a.format(tmp=tmp_path) for a in args))
    assert debug.returncode == 1 and "Traceback" in debug.stderr


def test_usage_lists_the_commands():
    result = cli()
    assert result.returncode == 2
    for command in ("collect", "train", "eval", "navigate", "bench"):
        assert command in result.stderr
