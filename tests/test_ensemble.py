"""Ensembles of trained runs: written and loaded as a run, predicting and planning on their members' mean."""

import json
import shutil

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from fdm_jax.__main__ import main
from fdm_jax.models import runs
from fdm_jax.plan.api import make_planner
from fdm_jax.plan.model import planning_model
from fdm_jax.plan.mppi import MPPIConfig
from fdm_jax.train.losses import FDMLossConfig
from fdm_jax.train.synthetic import SMALL_FDM_CONFIG, half_command_windows
from fdm_jax.train.trainer import TrainConfig, fit


def train_member(run_dir, seed):
    train, val = half_command_windows(128, seed=0), half_command_windows(32, seed=1)
    fit("fdm", SMALL_FDM_CONFIG, FDMLossConfig(), TrainConfig(epochs=1, batch_size=64, progress=False, seed=seed),
        train, np.arange(len(train)), val, np.arange(len(val)), run_dir)
    return run_dir


@pytest.fixture(scope="module")
def members(tmp_path_factory):
    root = tmp_path_factory.mktemp("members")
    return [train_member(root / f"seed{seed}", seed) for seed in (0, 1)]


@pytest.fixture(scope="module")
def ensemble(members, tmp_path_factory):
    out = tmp_path_factory.mktemp("ensemble") / "ens"
    main(["ensemble", "--out", str(out), "--member", str(members[0]), "--member", str(members[1])])
    return out


def member_mean(poses, probs):
    xy = np.mean([p[..., :2] for p in poses], axis=0)
    heading = np.mean([p[..., 2:] for p in poses], axis=0)
    return np.concatenate([xy, heading / np.linalg.norm(heading, axis=-1, keepdims=True)], -1), np.mean(probs, 0)


def test_an_ensemble_predicts_the_mean_of_its_members(members, ensemble):
    windows = half_command_windows(16, seed=2)[np.arange(16)]
    singles = [runs.load_model(path).predict(windows) for path in members]
    assert not np.allclose(singles[0][0], singles[1][0], atol=1e-3), "the seeds give distinct members"
    model = runs.load_model(ensemble)
    assert model.members == 2 and model.family.name == "fdm" and model.platform == "quadruped"
    assert model.num_params == 2 * runs.load_model(members[0]).num_params
    pose, prob = model.predict(windows)
    want_pose, want_prob = member_mean([s[0] for s in singles], [s[1] for s in singles])
    np.testing.assert_allclose(pose, want_pose, atol=1e-5)
    np.testing.assert_allclose(prob, want_prob, atol=1e-6)
    np.testing.assert_allclose(np.linalg.norm(pose[..., 2:], axis=-1), 1.0, atol=1e-5)
    # Self-contained: the members are copied, without their optimiser state.
    meta = runs.read_run_meta(ensemble)
    assert meta["members"] == ["members/0", "members/1"]
    assert not any(path.name == "train" for path in ensemble.rglob("*"))
    assert runs.best_checkpoint_epoch(ensemble) is None and runs.read_failure_threshold(ensemble) is None


def test_the_ensemble_plans_on_the_mean_forecast(members, ensemble):
    windows = half_command_windows(1, seed=3)[np.arange(1)]
    trained = runs.load_model(ensemble)
    ens = planning_model(trained)
    observation = {name: jnp.asarray(windows[name][0]) for name in ens.inputs}
    commands = jnp.asarray(half_command_windows(5, seed=4)[np.arange(5)]["commands"])
    models = [ens] + [planning_model(runs.load_model(path)) for path in members]
    forecasts = jax.jit(lambda params: [m.forecast(p, m.encode(p, observation), commands)
                                        for m, p in zip(models, params)])([m.params for m in models])
    want_pose, want_prob = member_mean([f[0] for f in forecasts[1:]], [f[1] for f in forecasts[1:]])
    np.testing.assert_allclose(forecasts[0][0], want_pose, atol=1e-5)
    np.testing.assert_allclose(forecasts[0][1], want_prob, atol=1e-6)
    planner = make_planner(trained, MPPIConfig(population=8, iterations=1))
    _, command, info = planner(planner.init(), observation, jnp.array([2.0, 0.0]),
                               jax.random.key(1))
    assert command.shape == (3,) and np.isfinite(np.asarray(info.pose)).all()


def test_a_member_copy_skips_what_an_interrupted_save_left(members, tmp_path):
    interrupted = tmp_path / "interrupted"
    shutil.copytree(members[0], interrupted)
    leftover = interrupted / "checkpoints" / "best" / "7.orbax-checkpoint-tmp-1"
    leftover.mkdir()  # orbax's temporary step, without the items a finished step holds
    runs.copy_model(interrupted, tmp_path / "copy")
    assert sorted(p.name for p in (tmp_path / "copy" / "checkpoints" / "best").iterdir()) == ["1"]
    np.testing.assert_array_equal(*(jax.tree.leaves(runs.load_model(path).variables)[0]
                                    for path in (members[0], tmp_path / "copy")))


def test_ensembles_of_unlike_or_too_few_members_are_refused(members, ensemble, tmp_path):
    other = tmp_path / "other_dropout"
    shutil.copytree(members[1], other)
    meta = runs.read_run_meta(other)
    meta["model_config"]["dropout"] = 0.5
    (other / runs.RUN_FILE).write_text(json.dumps(meta))
    cases = [([members[0], other], "model config"), ([members[0]], "two members"),
             ([members[0], ensemble], "is an ensemble itself")]
    for member_runs, message in cases:
        with pytest.raises(runs.CheckpointError, match=message):
            runs.write_ensemble(tmp_path / "refused", member_runs)
        assert not (tmp_path / "refused").exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".refused")], "no staging directory is left"
    with pytest.raises(FileExistsError, match="exists"):
        runs.write_ensemble(ensemble, members)
    with pytest.raises(runs.CheckpointError, match="only its members' best"):
        runs.load_model(ensemble, "last")


def test_fine_tuning_from_an_ensemble_names_its_members(ensemble, tmp_path):
    train = half_command_windows(64, seed=0)
    cfg = TrainConfig(epochs=1, batch_size=64, progress=False)
    with pytest.raises(runs.CheckpointError, match="ensemble of 2 models.*members"):
        fit("fdm", SMALL_FDM_CONFIG, FDMLossConfig(), cfg, train, np.arange(64), train,
            np.arange(64), tmp_path / "tuned", init=ensemble)
    assert not (tmp_path / "tuned").exists()
