"""The command line in a real subprocess: user errors are one clear message and exit code 2, never a
traceback (unless --debug); the usage names every command; nothing is printed about the optional warp
backend; --version; `import fdm_jax` changes no process setting; --help is fast."""

import importlib.metadata
import os
import pathlib
import subprocess
import sys

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]


def cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "fdm_jax", *args], cwd=ROOT, capture_output=True, text=True,
                          timeout=300)


@pytest.mark.parametrize("args,phrase", [
    (("collect", "--platform", "quadruped_scripted", "--world", "plane", "--out", "{tmp}/d", "--envs", "0"), "--envs must be"),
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


def test_usage_lists_every_command_apart_from_its_description():
    from fdm_jax.__main__ import COMMANDS

    result = cli()
    assert result.returncode == 2
    for command, (_, _, text) in COMMANDS.items():
        assert f"  {command}  " in result.stderr and text in result.stderr  # the longest name too


def test_a_parse_error_is_one_line_naming_the_flag_the_value_and_the_type(tmp_path):
    result = cli("collect", "--platform", "quadruped_scripted", "--world", "plane", "--out", str(tmp_path / "d"),
                 "--seconds", "abc")
    assert result.returncode == 2
    assert result.stderr == "python -m fdm_jax collect: error: --seconds takes FLOAT, got 'abc'\n"


def test_version_is_the_installed_package_version():
    result = cli("--version")
    assert result.returncode == 0 and result.stdout == f"fdm_jax {importlib.metadata.version('fdm_jax')}\n"


def python(code: str, **env: str) -> str:
    """What `code` prints in a fresh interpreter, with `env` added to the environment."""
    result = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=300,
                            env={**os.environ, **env})
    assert result.returncode == 0, result.stderr[-2000:]
    return result.stdout.strip()


def test_importing_the_package_changes_no_process_setting():
    assert python("import os, sys, fdm_jax; print(os.environ['XLA_FLAGS'], 'jax' in sys.modules)",
                  XLA_FLAGS="--xla_dump_to=/tmp/x") == "--xla_dump_to=/tmp/x False"


def test_configure_runtime_sets_the_scheduler_flag_and_the_cache_once_and_a_users_setting_wins(tmp_path):
    code = ("import os, jax, fdm_jax; fdm_jax.configure_runtime(); fdm_jax.configure_runtime(); "
            "print(os.environ['XLA_FLAGS'], '|', jax.config.jax_compilation_cache_dir)")
    assert python(code, XLA_FLAGS="--a=1", FDM_JAX_CACHE=str(tmp_path)) == (
        f"--a=1 --xla_cpu_enable_concurrency_optimized_scheduler=false | {tmp_path}")
    mine = "--xla_cpu_enable_concurrency_optimized_scheduler=true"
    assert python(code, XLA_FLAGS=mine, FDM_JAX_CACHE=str(tmp_path)).startswith(f"{mine} |")


def test_help_needs_no_jax_once_rendered(tmp_path):
    """`python -m fdm_jax --help` never imports jax; a command's --help imports it the first time only (the
    text is cached), which makes it take milliseconds instead of seconds."""
    code = ("import sys; from fdm_jax.__main__ import main; main({argv}); "
            "print('jax' in sys.modules, file=sys.stderr)")
    for argv, imports in ((["--help"], "False"), (["train", "--help"], None), (["train", "--help"], "False")):
        result = subprocess.run([sys.executable, "-c", code.format(argv=argv)], cwd=ROOT, capture_output=True,
                                text=True, timeout=300, env={**os.environ, "HOME": str(tmp_path)})
        assert result.returncode == 0 and "usage: python -m fdm_jax" in result.stdout, result.stderr[-2000:]
        assert imports is None or result.stderr.strip() == imports, argv
