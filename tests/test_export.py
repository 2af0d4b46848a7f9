"""`python -m fdm_jax export`: the exported planner and model give the jitted ones' outputs, for any batch
size, and run in a process that cannot import flax or any of fdm_jax but the loader; export.json records
the planning settings it was given."""

import json
import shutil
import subprocess
import sys
import zipfile

import jax
import numpy as np
import pytest

import fdm_jax
from fdm_jax.__main__ import main
from fdm_jax.exported import SIDECAR, load_exported
from fdm_jax.configs import config_from_dict
from fdm_jax.models.runs import THRESHOLD_FILE, best_checkpoint_epoch, load_model
from fdm_jax.plan import MPPIConfig, make_planner
from fdm_jax.plan import export as E
from fdm_jax.plan.planners import learned_mppi_config, planning_config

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


# Settings other than every default; least_risky, because a one-epoch model rates every candidate risky
# and the planner would stop otherwise, so that equal commands say something.
SETTINGS = dict(path_weight=0.5, risk_threshold=0.3, unsafe_plan="least_risky", population=16, iterations=1,
                replan_ticks=10)


@pytest.fixture(scope="module")
def with_settings(small_fdm_run, tmp_path_factory):
    """The export of the one-epoch run with SETTINGS, for the CPU alone: (file, its export.json)."""
    out = tmp_path_factory.mktemp("settings") / "planner.fdmx"
    E.export_main(E.ExportArgs(run=small_fdm_run, out=out, platforms=("cpu",), check=False, **SETTINGS))
    with zipfile.ZipFile(out) as archive:
        return out, json.loads(archive.read(SIDECAR))


def test_export_json_holds_the_settings_given(with_settings):
    _, meta = with_settings
    assert meta["planner"]["settings"] == {**SETTINGS, "risk_threshold_from": "--risk-threshold", "replan_hz": 5.0}
    mppi = meta["planner"]["mppi"]
    assert (mppi["population"], mppi["iterations"], mppi["unsafe_plan"]) == (16, 1, "least_risky")
    assert (mppi["rewards"]["path_weight"], mppi["rewards"]["risk_threshold"]) == (0.5, 0.3)


def test_the_defaults_are_the_benchmarks_recommended_row(exported, small_fdm_run, tmp_path):
    """Per-step goal term 1, 2 Hz, the run's fitted threshold where it has one, else 0.5."""
    settings = exported[1]["planner"]["settings"]
    assert (settings["path_weight"], settings["replan_ticks"], settings["replan_hz"]) == (1.0, 25, 2.0)
    assert (settings["risk_threshold"], settings["risk_threshold_from"]) == (0.5, "the paper's")
    fitted = tmp_path / "run"
    shutil.copytree(small_fdm_run, fitted)
    fit = {"threshold": 0.2, "checkpoint_epoch": best_checkpoint_epoch(fitted)}
    (fitted / THRESHOLD_FILE).write_text(json.dumps(fit))
    trained = load_model(fitted)
    cfg, settings = E.export_config(E.ExportArgs(run=fitted, out=tmp_path / "x.fdmx"), trained)
    assert cfg.rewards.risk_threshold == settings["risk_threshold"] == 0.2
    assert settings["risk_threshold_from"] == f"the run's {THRESHOLD_FILE}"
    paper, _ = E.export_config(E.ExportArgs(run=fitted, out=tmp_path / "x.fdmx", fitted_threshold=False), trained)
    assert paper.rewards.risk_threshold == 0.5


def test_an_export_with_settings_plans_as_make_planner_with_their_config(with_settings, small_fdm_run):
    out, meta = with_settings
    trained = load_model(small_fdm_run)
    settings = {name: SETTINGS[name] for name in ("population", "iterations", "unsafe_plan", "path_weight",
                                                  "risk_threshold")}
    cfg = planning_config(learned_mppi_config("fdm", trained.platform), **settings)
    assert config_from_dict(MPPIConfig, meta["planner"]["mppi"]) == cfg
    planners = (load_exported(out), make_planner(trained, cfg))
    observation = E.sample_inputs(planners[0].inputs, 3, seed=5)
    goals = np.array([[3.0, 0.0], [1.0, 2.0], [-2.0, 1.0]], np.float32)
    states = [planner.init(batch=3) for planner in planners]
    for key in jax.random.split(jax.random.key(2), 3):  # warm-started calls
        results = [planner(state, observation, goals, key) for planner, state in zip(planners, states)]
        for leaf, want in zip(*(jax.tree_util.tree_leaves(result) for result in results)):
            np.testing.assert_array_equal(np.asarray(leaf), np.asarray(want))
        states = [state for state, _, _ in results]
        assert np.abs(np.asarray(results[1][1])).max() > 0.01  # it moves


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


def test_a_directory_is_no_exported_planner_and_the_error_says_what_to_pass(small_fdm_run, tmp_path):
    with pytest.raises(IsADirectoryError, match=r"export --run .* --out planner.fdmx"):
        load_exported(small_fdm_run)  # a training run
    with pytest.raises(IsADirectoryError, match="pass the .fdmx file"):
        load_exported(tmp_path)


def test_export_refuses_an_existing_directory_as_its_out_before_any_work(small_fdm_run, tmp_path, capsys):
    with pytest.raises(SystemExit) as stop:
        main(["export", "--run", str(small_fdm_run), "--out", str(tmp_path)])
    assert stop.value.code == 2 and "--out" in capsys.readouterr().err
