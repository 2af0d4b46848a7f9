"""Training: learning on synthetic dynamics, checkpoints (save, load, resume, refusals), NaN handling, CLI."""

import dataclasses
import json
import pathlib
import shutil

import jax
import numpy as np
import pytest

from fdm_jax.eval.metrics import predicted_failing, truly_failing
from fdm_jax.models.const_vel import ConstantVelocityModel
from fdm_jax.models.fdm import FDMConfig
from fdm_jax.models import runs
from fdm_jax.stats import failure_scores
from fdm_jax.train import checkpoint as ckpt
from fdm_jax.train.families import get_training_family
from fdm_jax.train.losses import FDMLossConfig
from fdm_jax.train.optim import OptimConfig, make_optimizer, make_plateau
from fdm_jax.train.synthetic import SMALL_FDM_CONFIG, InMemoryDataset, half_command_windows, wall_windows
from fdm_jax.train.trainer import LABEL_FIELDS, NonFiniteInputError, TrainConfig, initial_state, fit, make_train_step

SMALL = SMALL_FDM_CONFIG


def run_fit(config, train, val, run_dir, epochs, batch_size, resume=False):
    cfg = TrainConfig(epochs=epochs, batch_size=batch_size, progress=False)
    return fit("fdm", config, FDMLossConfig(), cfg, train, np.arange(len(train)), val, np.arange(len(val)),
               run_dir, resume=resume)


def final_errors(pose, windows):
    return np.linalg.norm(pose[:, -1, :2] - windows["future_pose"][:, -1, :2], axis=-1)


@pytest.fixture(scope="module")
def half_run(tmp_path_factory):
    run_dir = tmp_path_factory.mktemp("half") / "run"
    run_fit(FDMConfig(), half_command_windows(1024, seed=0), half_command_windows(256, seed=1), run_dir, 3, 128)
    return run_dir


@pytest.fixture(scope="module")
def small_run(tmp_path_factory):
    run_dir = tmp_path_factory.mktemp("small") / "run"
    summary = run_fit(SMALL, half_command_windows(256, seed=0), half_command_windows(64, seed=1), run_dir, 2, 64)
    return run_dir, summary


def test_learns_that_the_robot_achieves_half_its_command(half_run):
    model = runs.load_model(half_run)
    test = half_command_windows(512, seed=2)
    windows = test[np.arange(len(test))]
    pose, _ = model.predict(windows)
    const_pose, _ = ConstantVelocityModel().predict(windows)
    assert final_errors(pose, windows).mean() < 0.2 * final_errors(const_pose, windows).mean()


def test_failure_head_learns_a_visible_wall(tmp_path):
    run_dir = tmp_path / "run"
    run_fit(FDMConfig(), wall_windows(1024, seed=0), wall_windows(256, seed=1), run_dir, 4, 128)
    test = wall_windows(512, seed=2)
    windows = test[np.arange(len(test))]
    _, prob = runs.load_model(run_dir).predict(windows)
    scores = failure_scores(predicted_failing(prob), truly_failing(windows["future_failure"]))
    assert scores["f1"] > 0.9, scores
    # The threshold fitted on a validation collection: at least as good there as 0.5, stored with the run.
    from fdm_jax.eval.threshold import ThresholdArgs, threshold_main

    assert runs.read_failure_threshold(run_dir) is None
    fitted = threshold_main(ThresholdArgs(run=run_dir, val=write_collection(tmp_path / "val", wall_windows(256, seed=3))))
    assert 0.0 < fitted["threshold"] < 1.0 and fitted["f1"] >= fitted["f1_at_paper_threshold"]
    assert runs.read_failure_threshold(run_dir) == fitted["threshold"]
    at_fitted = failure_scores(predicted_failing(prob, fitted["threshold"]), truly_failing(windows["future_failure"]))
    assert at_fitted["f1"] > 0.9, at_fitted
    stamped = json.loads((run_dir / runs.THRESHOLD_FILE).read_text())
    assert stamped["checkpoint_epoch"] == runs.best_checkpoint_epoch(run_dir) is not None
    for bad, message in (({"threshold": 1.5}, "not a probability"),
                         ({"checkpoint_epoch": stamped["checkpoint_epoch"] + 1}, "best checkpoint is now epoch")):
        (run_dir / runs.THRESHOLD_FILE).write_text(json.dumps({**stamped, **bad}))
        with pytest.raises(ValueError, match=message):
            runs.read_failure_threshold(run_dir)


def test_run_directory_records_every_epoch(small_run):
    run_dir, summary = small_run
    lines = [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]
    assert [line["epoch"] for line in lines] == [1, 2]
    assert {"train_loss", "val_loss", "val_final_error_m", "val_f1", "learning_rate"} <= set(lines[0])
    assert summary["best_val_loss"] == min(line["val_loss"] for line in lines)
    meta = runs.read_run_meta(run_dir)
    assert meta["platform"] == "quadruped" and meta["input_shapes"]["history_proprio"] == [10, 60]


def test_loaded_best_model_reproduces_its_validation_metrics(small_run):
    run_dir, summary = small_run
    model = runs.load_model(run_dir, "best")
    val = half_command_windows(64, seed=1)
    windows = val[np.arange(len(val))]
    pose, prob = model.predict(windows)
    assert pose.shape == (64, 10, 4) and prob.shape == (64, 10)
    best = [json.loads(l) for l in (run_dir / "metrics.jsonl").read_text().splitlines()][summary["best_epoch"] - 1]
    np.testing.assert_allclose(final_errors(pose, windows).mean(), best["val_final_error_m"], rtol=1e-4)
    assert model.num_params == sum(np.size(p) for p in jax.tree_util.tree_leaves(model.variables["params"]))
    # The normalisation statistics travel with the model.
    proprio = windows["history_proprio"].reshape(-1, 60)
    train_proprio = half_command_windows(256, seed=0)[np.arange(256)]["history_proprio"].reshape(-1, 60)
    np.testing.assert_allclose(model.normalizer.proprio_mean, train_proprio.mean(axis=0), atol=1e-5)
    assert not np.allclose(model.normalizer.proprio_mean, proprio.mean(axis=0), atol=1e-5)


def test_resume_continues_as_if_uninterrupted(small_run, tmp_path):
    run_dir, _ = small_run
    resumed = tmp_path / "resumed"
    shutil.copytree(run_dir, resumed)
    train, val = half_command_windows(256, seed=0), half_command_windows(64, seed=1)
    run_fit(SMALL, train, val, resumed, 3, 64, resume=True)
    straight = tmp_path / "straight"
    run_fit(SMALL, train, val, straight, 3, 64)
    a = runs.load_model(resumed, "last").variables
    b = runs.load_model(straight, "last").variables
    jax.tree_util.tree_map(lambda x, y: np.testing.assert_allclose(x, y, rtol=1e-5, atol=1e-6), a, b)
    epochs = [json.loads(l)["epoch"] for l in (resumed / "metrics.jsonl").read_text().splitlines()]
    assert epochs == [1, 2, 3]
    assert runs.read_run_meta(resumed)["train_config"]["epochs"] == 3, "run.json records the latest call"


def test_fine_tuning_starts_from_the_init_runs_weights_and_normaliser(small_run, tmp_path):
    run_dir, _ = small_run
    base = runs.load_model(run_dir)
    other = half_command_windows(128, seed=5)  # other windows: a normaliser fitted on them would differ
    cfg = TrainConfig(epochs=1, batch_size=64, progress=False,
                      optim=OptimConfig(learning_rate=1e-8, min_learning_rate=1e-10))
    args = ("fdm", SMALL, FDMLossConfig(), cfg, other, np.arange(len(other)), other, np.arange(64))
    fit(*args, tmp_path / "tuned", init=run_dir)
    tuned = runs.load_model(tmp_path / "tuned")
    jax.tree.map(np.testing.assert_array_equal, tuned.normalizer, base.normalizer)
    jax.tree.map(lambda a, b: np.testing.assert_allclose(a, b, atol=1e-6), tuned.variables, base.variables)
    assert runs.read_run_meta(tmp_path / "tuned")["init"] == str(run_dir)
    fresh = fit(*args, tmp_path / "fresh")
    assert fresh["best_val_loss"] > 1.5 * runs.read_history(tmp_path / "tuned")[-1]["val_loss"]
    with pytest.raises(runs.CheckpointError, match="--init .* model config"):
        fit("fdm", FDMConfig(), *args[2:], tmp_path / "bigger", init=run_dir)
    assert not (tmp_path / "bigger").exists(), "refused before anything is written"


def test_a_fine_tune_takes_the_init_runs_architecture(small_run, tmp_path):
    from fdm_jax.train.cli import TrainArgs, train_main

    run_dir, _ = small_run
    data = write_collection(tmp_path / "data", half_command_windows(64, seed=6))
    args = TrainArgs(out=tmp_path / "tuned", data=(data,), init=run_dir, epochs=1, batch_size=32, progress=False)
    train_main(args)  # no architecture flags: the small model, not the family's default
    assert runs.read_run_meta(tmp_path / "tuned")["model_config"] == runs.read_run_meta(run_dir)["model_config"]
    with pytest.raises(ValueError, match="trained with ablation 'none'.* leave --ablation out"):
        train_main(dataclasses.replace(args, out=tmp_path / "blind", ablation="no_height_scan"))
    with pytest.raises(ValueError, match="holds a 'fdm' model; fine-tune it with --model fdm, not kim"):
        train_main(dataclasses.replace(args, out=tmp_path / "kim", model="kim"))


def test_an_existing_run_is_not_overwritten(small_run):
    run_dir, _ = small_run
    with pytest.raises(runs.CheckpointError, match="--resume to continue it, --overwrite"):
        run_fit(SMALL, half_command_windows(64, seed=0), half_command_windows(16, seed=1), run_dir, 1, 32)


def test_a_run_stopped_in_its_first_epoch_leaves_nothing_to_resume_and_resume_starts_it(tmp_path):
    train, val = half_command_windows(64, seed=0), half_command_windows(16, seed=1)
    broken = with_nan_commands(train, row=40)  # stops the first epoch part way, as a crash would
    with pytest.raises(NonFiniteInputError):
        run_fit(SMALL, broken, val, tmp_path / "run", 1, 16)
    assert not (tmp_path / "run" / runs.RUN_FILE).exists()  # written with the first checkpoint only
    run_fit(SMALL, train, val, tmp_path / "run", 1, 16, resume=True)  # resumes from nothing: a fresh run
    assert runs.load_model(tmp_path / "run").num_params > 0


def test_overwrite_replaces_a_run_after_the_inputs_are_checked(small_run, tmp_path):
    run_dir, _ = small_run
    copy = tmp_path / "copy"
    shutil.copytree(run_dir, copy)
    (copy / runs.THRESHOLD_FILE).write_text('{"threshold": 0.4, "checkpoint_epoch": 2}')  # fitted on the old run
    cfg = TrainConfig(epochs=1, batch_size=32, progress=False)
    train, val = half_command_windows(64, seed=0), with_nan_commands(half_command_windows(16, seed=1), row=0)
    with pytest.raises(NonFiniteInputError):  # a bad input: the old run stays as it was
        fit("fdm", SMALL, FDMLossConfig(), cfg, train, np.arange(64), val, np.arange(16), copy, overwrite=True)
    assert len((copy / "metrics.jsonl").read_text().splitlines()) == 2
    val = half_command_windows(16, seed=1)
    fit("fdm", SMALL, FDMLossConfig(), cfg, train, np.arange(64), val, np.arange(16), copy, overwrite=True)
    assert len((copy / "metrics.jsonl").read_text().splitlines()) == 1
    assert not (copy / runs.THRESHOLD_FILE).exists()
    with pytest.raises(ValueError, match="give one of them"):
        fit("fdm", SMALL, FDMLossConfig(), cfg, train, np.arange(64), val, np.arange(16), copy, resume=True,
            overwrite=True)


def test_refuses_another_platform(small_run):
    run_dir, _ = small_run
    with pytest.raises(runs.CheckpointError, match="quadruped"):
        runs.load_model(run_dir, platform="wheeled")


def test_refuses_windows_of_another_input_size(small_run):
    run_dir, _ = small_run
    model = runs.load_model(run_dir)
    other = half_command_windows(4, seed=3, proprio_dim=12 + 4 * 4)
    with pytest.raises(ValueError, match="history_proprio"):
        model.predict(other[np.arange(4)])
    with pytest.raises(runs.CheckpointError, match="input_shapes"):
        run_fit(SMALL, other, other, run_dir, 3, 4, resume=True)


def test_refuses_a_checkpoint_that_does_not_fit_its_configuration(small_run, tmp_path):
    run_dir, _ = small_run
    edited = tmp_path / "edited"
    shutil.copytree(run_dir, edited)
    meta = runs.read_run_meta(edited)
    meta["model_config"]["forecast_hidden"] = 32
    ckpt.write_run_meta(edited, meta)
    with pytest.raises(runs.CheckpointError, match="checkpoint"):
        runs.load_model(edited)


def test_refuses_corrupt_files(small_run, tmp_path):
    run_dir, _ = small_run
    broken = tmp_path / "broken"
    shutil.copytree(run_dir, broken)
    data_files = [p for p in (broken / "checkpoints" / "best").rglob("*") if p.is_file() and "model" in p.parts
                  and p.stat().st_size > 1000]
    assert data_files
    for path in data_files:
        path.write_bytes(b"\0garbage" * 16)
    with pytest.raises(runs.CheckpointError, match="cannot be read"):
        runs.load_model(broken)
    (broken / runs.RUN_FILE).write_text("{not json")
    with pytest.raises(runs.CheckpointError, match="corrupt"):
        runs.load_model(broken)
    with pytest.raises(runs.CheckpointError, match="not a training run"):
        runs.load_model(tmp_path / "nothing")


def with_nan_commands(ds: InMemoryDataset, row: int) -> InMemoryDataset:
    arrays = {k: v.copy() for k, v in ds.arrays.items()}
    arrays["commands"][row, 3, 0] = np.nan
    return InMemoryDataset(arrays, ds.metadata)


def test_nan_windows_are_refused_before_any_step_uses_them(tmp_path):
    train = with_nan_commands(half_command_windows(64, seed=0), row=5)
    with pytest.raises(NonFiniteInputError, match=r"training windows \[5\] .* NaN or inf in 'commands'"):
        run_fit(SMALL, train, half_command_windows(16, seed=1), tmp_path / "run", 1, 64)
    # A NaN height scan too, although augmentation would replace it by the no-hit value.
    arrays = {k: v.copy() for k, v in half_command_windows(64, seed=0).arrays.items()}
    arrays["height_scan"][7, 3, 4] = np.inf
    with pytest.raises(NonFiniteInputError, match=r"training windows \[7\]"):
        run_fit(SMALL, InMemoryDataset(arrays, train.metadata), half_command_windows(16, seed=1), tmp_path / "run2", 1, 64)
    # A NaN validation window is refused before the run directory is written.
    val = with_nan_commands(half_command_windows(16, seed=1), row=2)
    with pytest.raises(NonFiniteInputError, match=r"validation windows \[2\]"):
        run_fit(SMALL, half_command_windows(64, seed=0), val, tmp_path / "run3", 1, 64)
    assert not (tmp_path / "run3").exists()
    # And a trained model refuses to predict from them.
    run_fit(SMALL, half_command_windows(64, seed=0), half_command_windows(16, seed=1), tmp_path / "run4", 1, 64)
    with pytest.raises(ValueError, match=r"windows \[2\] hold NaN or inf in 'commands'"):
        runs.load_model(tmp_path / "run4").predict(val[np.arange(4)])


def test_a_nan_batch_leaves_the_weights_untouched():
    family = get_training_family("fdm")
    windows = with_nan_commands(half_command_windows(8, seed=0), row=1)[np.arange(8)]
    shapes = {k: windows[k].shape[1:] for k in family.model.input_fields}
    module = family.model.build(SMALL, shapes)
    optim = OptimConfig()
    optimizer, plateau = make_optimizer(optim), make_plateau(optim)
    state = initial_state(family, module, windows, optimizer, plateau, jax.random.key(0))
    before = jax.tree_util.tree_map(np.asarray, state.variables)
    normalizer = family.fit_normalizer(half_command_windows(8, seed=0), np.arange(8))
    step = make_train_step(family, module, FDMLossConfig(), optimizer, None)
    fields = {k: windows[k] for k in family.model.input_fields + ("future_pose", "future_failure")}
    state, metrics = step(state, normalizer, fields, jax.random.key(1))
    assert not bool(metrics["finite"])
    jax.tree_util.tree_map(np.testing.assert_array_equal, jax.tree_util.tree_map(np.asarray, state.variables), before)
    assert int(state.step) == 0


def write_collection(path, ds: InMemoryDataset):
    """A collection directory as `collect` leaves it, holding the windows of ds."""
    from fdm_jax.data import storage
    from fdm_jax.io import write_json_atomic
    from fdm_jax.terrain.grid import World

    root = storage.create_store(path, World.from_heights(np.zeros((8, 8), np.float32), 0.1))
    storage.append_windows(root, ds[np.arange(len(ds))])
    write_json_atomic(path / storage.METADATA_NAME,
                      {"platform": ds.metadata["platform"], "windows": len(ds), **storage.window_record(root)})
    return path


def tensorboard_scalars(logdir) -> dict[str, list[tuple[int, float]]]:
    """tag -> [(step, value)] of the event files in logdir, read with tensorboardX's own protobufs."""
    import struct

    from tensorboardX.proto import event_pb2

    scalars = {}
    for path in sorted(logdir.glob("events.out.tfevents.*")):
        data = path.read_bytes()
        offset = 0
        while offset < len(data):  # TFRecord: uint64 length, uint32 crc, payload, uint32 crc
            (length,) = struct.unpack("<Q", data[offset:offset + 8])
            event = event_pb2.Event.FromString(data[offset + 12:offset + 12 + length])
            offset += 16 + length
            for value in event.summary.value:
                scalars.setdefault(value.tag, []).append((event.step, value.simple_value))
    return scalars


def test_train_cli_on_collected_windows(tmp_path):
    from fdm_jax.train.cli import TrainArgs, train_main

    data = write_collection(tmp_path / "train_data", half_command_windows(128, seed=0))
    out = tmp_path / "run"
    summary = train_main(TrainArgs(out=out, data=(data,), epochs=1, batch_size=64, progress=False,
                                   tensorboard=tmp_path / "tb"))
    assert summary["epochs"] == 1 and summary["num_params"] == 1_076_172
    assert json.loads((out / "metrics.json").read_text())["best_epoch"] == 1
    model = runs.load_model(out)
    pose, _ = model.predict(half_command_windows(3, seed=5)[np.arange(3)])
    assert pose.shape == (3, 10, 4) and np.all(np.isfinite(pose))
    # --tensorboard: the epoch's scalars as TensorBoard events.
    events = tensorboard_scalars(tmp_path / "tb")
    assert {"train/loss", "val/loss", "val/f1", "learning_rate"} <= set(events) and events["val/loss"][0][0] == 1
    # Resuming a finished run is a no-op: the summary of the real training stays.
    before = (out / "metrics.json").read_bytes()
    again = train_main(TrainArgs(out=out, data=(data,), epochs=1, batch_size=64, progress=False, resume=True))
    assert (out / "metrics.json").read_bytes() == before and again["wall_s"] == summary["wall_s"]
    # Continuing it for more epochs on other data is refused; on the same data it goes on.
    other = write_collection(tmp_path / "other_data", half_command_windows(128, seed=3))
    (out / "metrics.json").unlink()
    with pytest.raises(runs.CheckpointError, match="cannot resume .* its data"):
        train_main(TrainArgs(out=out, data=(other,), epochs=2, batch_size=64, progress=False, resume=True))
    assert train_main(TrainArgs(out=out, data=(data,), epochs=2, batch_size=64, progress=False, resume=True))["epochs"] == 2


def test_train_cli_needs_data_or_rounds(tmp_path):
    from fdm_jax.train.cli import TrainArgs, train_main

    with pytest.raises(ValueError, match="--data"):
        train_main(TrainArgs(out=tmp_path / "run"))
    with pytest.raises(ValueError, match="--init fine-tunes on collected windows"):
        train_main(TrainArgs(out=tmp_path / "run", rounds=2, init=tmp_path / "base"))
    with pytest.raises(ValueError, match="--schedule cosine decays over a run's epochs"):
        train_main(TrainArgs(out=tmp_path / "run", rounds=2, schedule="cosine"))
    assert not (tmp_path / "run").exists(), "refused before anything is collected"


def test_cosine_schedule_decays_to_the_floor_over_the_run_and_resumes_only_as_laid_out(tmp_path):
    train, val = half_command_windows(256, seed=0), half_command_windows(64, seed=1)
    optim = OptimConfig(learning_rate=1e-3, min_learning_rate=1e-5, schedule="cosine")

    class Stop(Exception):
        pass

    def stop_after_two(line):
        if line["epoch"] == 2:
            raise Stop

    def cosine_fit(run_dir, epochs=3, lr=1e-3, resume=False, on_epoch=None):
        cfg = TrainConfig(epochs=epochs, batch_size=64, progress=False,
                          optim=dataclasses.replace(optim, learning_rate=lr))
        return fit("fdm", SMALL, FDMLossConfig(), cfg, train, np.arange(256), val, np.arange(64), run_dir,
                   resume=resume, on_epoch=on_epoch)

    cosine_fit(tmp_path / "run")
    rates = [line["learning_rate"] for line in runs.read_history(tmp_path / "run")]
    steps = 3 * 256 // 64
    expected = [1e-5 + (1e-3 - 1e-5) * 0.5 * (1 + np.cos(np.pi * min(e * 4, steps) / steps)) for e in (1, 2, 3)]
    np.testing.assert_allclose(rates, expected, rtol=1e-5)  # after the last step: the floor
    assert runs.read_run_meta(tmp_path / "run")["schedule_steps"] == steps
    # Stopped after epoch 2 (with half a log line written since), it resumes where the schedule stood.
    stopped = tmp_path / "stopped"
    with pytest.raises(Stop):
        cosine_fit(stopped, on_epoch=stop_after_two)
    with open(stopped / "metrics.jsonl", "a") as f:
        f.write('{"epoch": 3, "train_')
    for change, message in (({"epochs": 4}, "its schedule_steps is 12, this run's is 16"),
                            ({"lr": 2e-3}, r"optim.learning_rate \(0.001 there, 0.002 now\)")):
        with pytest.raises(runs.CheckpointError, match=message):
            cosine_fit(stopped, resume=True, **change)
    cosine_fit(stopped, resume=True)
    np.testing.assert_allclose([line["learning_rate"] for line in runs.read_history(stopped)], rates, rtol=1e-6)
    jax.tree.map(lambda a, b: np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-6),
                 runs.load_model(stopped, "last").variables, runs.load_model(tmp_path / "run", "last").variables)


def test_occlusion_hides_what_lies_behind_a_wall():
    from fdm_jax.train.augment import AugmentConfig, occlusion_mask

    scan = np.zeros((2, 60, 46), np.float32)  # flat ground 0.5 m below the base
    scan[1, :, 20:22] = 1.0  # a 0.5 m wall (above the cameras) at x = 1.5 .. 1.6 m
    occluded = np.asarray(occlusion_mask(jax.numpy.asarray(scan), AugmentConfig()))
    assert not occluded[0].any()
    assert not occluded[1, 30, :21].any()  # up to the wall's face
    assert occluded[1, 30, 22:].all()  # everything behind it


def test_every_window_of_a_batch_is_occluded_half_the_time():
    """Occlusion picks its half of the batch at random each step, not by position in the batch."""
    from fdm_jax.train.augment import NO_HIT, AugmentConfig, augment_batch

    cfg = AugmentConfig(max_missing_patches=0, height_scan_noise=0.0)
    windows = half_command_windows(8, seed=0)[np.arange(8)]
    windows["height_scan"] = np.zeros_like(windows["height_scan"])
    windows["height_scan"][:, :, 20:22] = 1.0  # a wall in every scan: the cells behind it are occluded
    step = jax.jit(lambda key: augment_batch(key, windows, cfg)["height_scan"])
    hidden = np.stack([np.asarray(step(jax.random.key(i)))[:, 30, 30] == NO_HIT for i in range(200)])
    assert np.all(hidden.sum(axis=1) == 4)  # exactly half of each batch
    assert np.all(np.abs(hidden.mean(axis=0) - 0.5) < 0.15)  # and every row about half the time


def test_augmentation_noise_stays_within_its_ranges():
    from fdm_jax.train.augment import NO_HIT, AugmentConfig, augment_batch, proprio_noise_scale

    cfg = AugmentConfig(max_missing_patches=0, occluded_fraction=0.0)
    windows = half_command_windows(16, seed=0)[np.arange(16)]
    windows["height_scan"][:, :5] = NO_HIT
    out = augment_batch(jax.random.key(0), windows, cfg)
    noise = np.asarray(out["history_proprio"]) - windows["history_proprio"]
    scale = proprio_noise_scale(cfg, 60)
    assert np.all(np.abs(noise) <= scale + 1e-6)
    assert np.all(noise[..., scale == 0] == 0)  # commands and actions are known exactly
    assert np.abs(noise[..., scale > 0]).max() > 0.5 * scale.max()
    scan_noise = np.asarray(out["height_scan"]) - windows["height_scan"]
    assert np.all(np.asarray(out["height_scan"])[:, :5] == NO_HIT)  # no hit stays no hit
    assert np.abs(scan_noise).max() <= cfg.height_scan_noise + 1e-6


def test_planner_driven_collection_uses_the_current_model(tmp_path):
    """Later training rounds mix in envs driven by MPPI with the run's own model (the paper's 0 -> 40 %)."""
    from fdm_jax.data import open_dataset
    from fdm_jax.data.collect import CollectArgs, collect_main
    from fdm_jax.data.storage import open_store
    from fdm_jax.plan.driven import collection_rollout
    from fdm_jax.train.cli import TrainArgs, train_main

    run = tmp_path / "run"
    train_main(TrainArgs(out=run, data=(write_collection(tmp_path / "d", half_command_windows(64, seed=0)),),
                         epochs=1, batch_size=64, progress=False))
    out = tmp_path / "mixed"
    meta = collect_main(CollectArgs(platform="quadruped", world="plane", out=out, envs=4, seconds=6.0,
                                    batch_envs=4, backend="mujoco", planner_share=0.5, planner_run=run,
                                    planner_explore=0.2, progress=False), rollout_for=collection_rollout)
    assert meta["planner_share"] == 0.5 and meta["planner_explore"] == 0.2 and len(open_dataset(out)) >= 0
    commands = np.asarray(open_store(out)["trajectories"]["command"])  # [envs, T, 3]
    random_envs, planned_envs = commands[:2], commands[2:]
    # The planner's commands stay in its own ranges and are held for one 0.5 s prediction step each.
    assert np.all(planned_envs[..., 0] <= 1.0 + 1e-6) and np.all(np.abs(planned_envs[..., 2]) <= 0.66 + 1e-6)
    steps = planned_envs[:, :-1].reshape(2, -1, 25, 3)
    np.testing.assert_array_equal(steps, np.broadcast_to(steps[:, :, :1], steps.shape))
    assert not np.allclose(random_envs, planned_envs)


def test_matmul_flops_counts_every_scan_step_and_the_backward_pass():
    from fdm_jax.perf import matmul_flops

    x = jax.numpy.ones((32, 32))
    one_step = 2 * 32**3

    def run(x, length):
        return jax.lax.scan(lambda c, _: (jax.numpy.tanh(c @ x), None), x, None, length=length)[0]

    assert matmul_flops(jax.make_jaxpr(lambda x: run(x, 10))(x)) == 10 * one_step
    # Backward of c @ x: one matmul for each operand's gradient.
    grad = jax.grad(lambda x: jax.numpy.sum(run(x, 10)))
    assert matmul_flops(jax.make_jaxpr(grad)(x)) == 30 * one_step

    # A 3x3 convolution of 2 to 4 channels on 5x5 outputs: 2 FLOPs per MAC, 3*3*2 MACs per output value.
    image, kernel = jax.numpy.ones((1, 7, 7, 2)), jax.numpy.ones((3, 3, 2, 4))
    conv = jax.make_jaxpr(lambda a, k: jax.lax.conv_general_dilated(
        a, k, (1, 1), "VALID", dimension_numbers=("NHWC", "HWIO", "NHWC")))(image, kernel)
    assert matmul_flops(conv) == 2 * (5 * 5 * 4) * (3 * 3 * 2)


def test_bench_counts_model_flops_per_sample_without_the_blocked_cnn_recompute(tmp_path):
    """The blocked CNN recomputes its forward in the backward pass; the bench's model FLOPs leave that out,
    and per sample they do not depend on the batch."""
    from fdm_jax.perf import matmul_flops
    from fdm_jax.train.bench import _loss_fn, _model_flops_per_step, bench_train

    family = get_training_family("fdm")
    n = 8
    data = half_command_windows(n, seed=0)
    raw = data[np.arange(n)]
    windows = {name: jax.numpy.asarray(raw[name]) for name in family.model.input_fields + LABEL_FIELDS}
    module = family.model.build(FDMConfig(), {name: raw[name].shape[1:] for name in family.model.input_fields}).clone(cnn_chunk=4)
    variables = family.model.init(module, jax.random.key(0), windows)
    normalizer = family.fit_normalizer(data, np.arange(n))

    loss = _loss_fn(family, module, variables, normalizer, windows)
    blocked = matmul_flops(jax.make_jaxpr(jax.grad(loss))(variables["params"], jax.random.key(1)))
    model = _model_flops_per_step(family, module, variables, normalizer, windows)
    # Per scan: 54 x 40 outputs of a 7x7 conv to 32 channels, then 3x3 stride-2 convs 32->64, 64->128, 128->256.
    cnn_forward = 2 * (54 * 40 * 32 * 49 + 13 * 9 * 64 * 288 + 6 * 4 * 128 * 576 + 2 * 1 * 256 * 1152)
    assert blocked - model == n * cnn_forward

    result = bench_train(tmp_path / "bench.json", steps=2, batch=64)["train"]
    assert json.loads((tmp_path / "bench.json").read_text())["train"]["batch"] == 64
    assert result["flops_per_sample"] == model / n
    assert result["ratio"] == pytest.approx(result["model_gflops"] / result["matmul_gflops"])
    assert result["samples_per_s"] == pytest.approx(64 / result["seconds"]["step"])
    parts = result["seconds"]
    assert set(parts) == {"step", "augment", "forward", "forward_backward", "cnn_forward_backward"}
    assert all(np.isfinite(v) and v > 0 for v in parts.values())


def test_holdout_keeps_each_env_on_one_side():
    """An env's windows overlap in time: validation holds out whole envs, about the fraction asked."""
    from fdm_jax.train.loader import holdout_split

    groups = np.repeat(np.arange(50), 20)  # 50 envs of 20 windows
    train_idx, val_idx = holdout_split(len(groups), 0.1, seed=3, groups=groups)
    assert not set(groups[train_idx]) & set(groups[val_idx])
    assert len(train_idx) + len(val_idx) == len(groups) and 80 <= len(val_idx) <= 120
    plain_train, plain_val = holdout_split(len(groups), 0.1, seed=3)
    assert set(groups[plain_train]) & set(groups[plain_val])  # a window-level split mixes them
    # A fraction that whole envs reach only by taking them all still keeps one env for training.
    two = np.repeat([0, 1], 10)
    train_idx, val_idx = holdout_split(len(two), 0.6, seed=0, groups=two)
    assert len(set(two[train_idx])) == len(set(two[val_idx])) == 1 and len(val_idx) == 10


def test_model_and_loss_changes_are_applied_by_field_and_refused_by_unknown_name():
    from fdm_jax.configs import with_assignments

    changed = with_assignments(FDMConfig(), ("dropout=0.0", "state_head_features=[256, 128]", "ablation=no_state"),
                               "model-set")
    assert changed.dropout == 0.0 and changed.state_head_features == (256, 128) and changed.ablation == "no_state"
    assert with_assignments(FDMLossConfig(), ("failure_weight=1",), "loss-set").failure_weight == 1
    with pytest.raises(ValueError, match="--loss-set 'failure=1'.*failure_weight"):
        with_assignments(FDMLossConfig(), ("failure=1",), "loss-set")
    with pytest.raises(ValueError, match="FIELD=VALUE"):
        with_assignments(FDMConfig(), ("dropout",), "model-set")


class _EnvWindows:
    """A stand-in collection: `n` windows of `envs` envs (consecutive windows share an env)."""

    def __init__(self, n, envs, platform="quadruped"):
        self.metadata = {"platform": platform}
        self.env_id = np.repeat(np.arange(envs), n // envs)

    def __len__(self):
        return len(self.env_id)

    def column(self, name):
        return {"env_id": self.env_id}[name]


def test_mixing_adds_the_ratio_of_whole_mixed_in_envs_and_keeps_validation_on_data(monkeypatch, tmp_path):
    from fdm_jax.train import cli
    from fdm_jax.data.dataset import ConcatDataset

    real, sim = ConcatDataset([_EnvWindows(100, 10)]), ConcatDataset([_EnvWindows(1000, 100)])
    monkeypatch.setattr(cli, "_open", lambda paths: {("sim",): sim, ("other",): ConcatDataset(
        [_EnvWindows(100, 10, "wheeled")])}[tuple(map(str, paths))])
    args = cli.TrainArgs(data=(tmp_path,), out=tmp_path / "run", mix_data=(pathlib.Path("sim"),), mix_ratio=2.0)
    train_idx = np.arange(80)
    combined, idx, val_data = cli._mixed(args, real, train_idx, real)
    mixed = idx[idx >= len(real)] - len(real)
    assert len(combined) == 1100 and val_data is combined and np.array_equal(idx[:80], train_idx)
    assert 120 <= len(mixed) <= 200 and len(np.unique(mixed)) == len(mixed)
    envs = np.unique(sim.column("env_id")[mixed])
    assert len(mixed) == 10 * len(envs), "whole envs"
    other_val = ConcatDataset([_EnvWindows(50, 5)])
    assert cli._mixed(args, real, train_idx, other_val)[2] is other_val
    with pytest.raises(ValueError, match="--mix-ratio must be positive"):
        cli._mixed(dataclasses.replace(args, mix_ratio=0.0), real, train_idx, real)
    with pytest.raises(ValueError, match="different platforms"):
        cli._mixed(dataclasses.replace(args, mix_data=(pathlib.Path("other"),)), real, train_idx, real)
    with pytest.raises(ValueError, match="--mix-data mixes"):
        cli.train_main(cli.TrainArgs(rounds=2, out=tmp_path / "r", mix_data=(pathlib.Path("sim"),)))
