"""`python -m fdm_jax export`: the exported planner and model give the jitted ones' outputs, for any batch
size, and run in a process that cannot import flax or any of fdm_jax but the loader."""

import subprocess
import sys
import zipfile

import jax
import numpy as np
import pytest

import fdm_jax
from fdm_jax.__main__ import main
from fdm_jax.exported import SIDECAR, load_exported
from fdm_jax.plan import export as E

# Only the loader may load: flax and every other fdm_jax package are refused in the subprocess.
BLOCK = """
import sys
class _Block:
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] == "flax" or (name.startswith("fdm_jax.") and name != "fdm_jax.exported"):
            raise ImportError(f"{name} is blocked")
sys.meta_path.insert(0, _Block())
"""


@pytest.fixture(scope="module")
def exported(small_fdm_run, tmp_path_factory):
    """The export of a one-epoch FDM run (16 candidates, 1 iteration)."""
    root = tmp_path_factory.mktemp("export")
    result = E.export_main(E.ExportArgs(run=small_fdm_run, out=root / "planner.fdmx", population=16, iterations=1))
    return root, result


def test_exported_planner_and_model_match_the_jitted_ones(exported):
    _, result = exported
    assert result["check"]["command_max_abs_diff"] <= 1e-6  # the same program, compiled from StableHLO
    assert result["check"]["predict_max_abs_diff"] <= 1e-5
    assert result["platforms"] == ["cpu", "cuda"] and result["planner"]["mppi"]["population"] == 16


def test_any_batch_size_runs_and_the_sidecar_describes_it(exported):
    root, _ = exported
    planner = load_exported(root / "planner.fdmx")
    for batch in (1, 5):
        observation = E.sample_inputs(planner.inputs, batch)
        state, command, info = planner(planner.init(batch=batch), observation, np.ones((batch, 2)), jax.random.key(0))
        assert state.mean.shape == (batch, 10, 3) and command.shape == (batch, 3)
        assert info.pose.shape == (batch, 16, 10, 4) and info.valid.shape == (batch,)
        assert np.all(np.isfinite(command))
    assert planner.meta["planner"]["outputs"]["info"]["valid"] == ["B", "bool"]
    with zipfile.ZipFile(root / "planner.fdmx") as archive:
        assert SIDECAR in archive.namelist()
    windows = E.sample_inputs({name: shape[1:] for name, shape in planner.meta["predict"]["inputs"].items()}, 7)
    pose, prob = planner.predict(windows)
    assert pose.shape == (7, 10, 4) and prob.shape == (7, 10)


def test_the_exported_planner_runs_without_flax_or_the_rest_of_fdm_jax(exported):
    root, _ = exported
    planner = load_exported(root / "planner.fdmx")
    observation = E.sample_inputs(planner.inputs, 2, seed=3)
    np.savez(root / "inputs.npz", **observation)
    _, want, _ = planner(planner.init(batch=2), observation, np.array([[3.0, 0.0], [0.0, 2.0]]), jax.random.key(1))
    code = BLOCK + f"""
import jax, numpy as np, fdm_jax
planner = fdm_jax.load_exported({str(root / "planner.fdmx")!r})
inputs = dict(np.load({str(root / "inputs.npz")!r}))
_, command, _ = planner(planner.init(batch=2), inputs, np.array([[3.0, 0.0], [0.0, 2.0]]), jax.random.key(1))
np.save({str(root / "command.npy")!r}, np.asarray(command))
assert not any(m.split(".")[0] == "flax" for m in sys.modules)
"""
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr[-3000:]
    np.testing.assert_array_equal(np.load(root / "command.npy"), np.asarray(want))


def test_a_file_that_is_not_an_export_is_named(tmp_path, capsys):
    bad = tmp_path / "planner.fdmx"
    bad.write_text("not a zip")
    with pytest.raises(ValueError, match="planner.fdmx is not an exported planner"):
        fdm_jax.load_exported(bad)
    with pytest.raises(SystemExit) as exit_info:
        main(["export", "--run", str(tmp_path / "nothing"), "--out", str(bad)])
    assert exit_info.value.code == 2 and "is not a training run" in capsys.readouterr().err
