"""The evaluation report built from tiny on-disk test sets (synthetic wall windows), constructed predictions
and a small untrained Kim et al. model."""

import functools
import json

import jax
import matplotlib.image
import numpy as np
import pytest
from PIL import Image

from fdm_jax.data import storage
from fdm_jax.data.dataset import open_dataset
from fdm_jax.eval import metrics as metrics_lib
from fdm_jax.eval import report
from fdm_jax.io import write_json_atomic
from fdm_jax.models import kim
from fdm_jax.models.const_vel import ConstantVelocityModel
from fdm_jax.terrain.grid import World
from fdm_jax import stats
from fdm_jax.train.synthetic import InMemoryDataset, wall_windows

HORIZON = 10
N_WINDOWS = {"plane": 37, "2d": 21}  # not multiples of the batch size: the last batch is padded
BATCH_SIZE = 16
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
SMALL_KIM = kim.KimConfig(state_features=(16, 16), command_features=(8,), command_encoding=8, lstm_hidden=8,
                          head_features=(8, 8))


def write_collection(path, world_name: str, windows: dict) -> None:
    """A finished collection as `collect` leaves it: the store with world and windows, then metadata.json."""
    world = World.from_heights(np.zeros((8, 8)), 0.1, name=world_name)
    root = storage.create_store(path, world)
    n = storage.append_windows(root, windows)
    write_json_atomic(path / storage.METADATA_NAME, {"windows": n, "platform": "quadruped", "world": world_name,
                                                     **storage.window_record(root)})


class SmallKim:
    """A small, untrained Kim et al. model behind the common `predict` interface."""

    def __init__(self, windows: dict):
        self.module = kim.KimFDM(SMALL_KIM)
        self.variables = kim.init_variables(self.module, jax.random.key(0), windows)

    def predict(self, windows):
        pose, prob = _predict(self.module, self.variables, kim.kim_inputs(windows))
        return np.asarray(pose), np.asarray(prob)


@functools.partial(jax.jit, static_argnames="module")
def _predict(module, variables, inputs):
    return kim.predictions(kim.apply_eval(module, variables, inputs))


class OffsetOracle:
    """Constructed predictions: the true path shifted by `offset_m` in x; failing windows flagged correctly."""

    def __init__(self, offset_m: float, predicts_failure: bool = True):
        self.offset_m = offset_m
        self.predicts_failure = predicts_failure

    def predict(self, windows):
        pose = np.array(windows["future_pose"], np.float32)
        pose[..., 0] += self.offset_m
        fails = np.any(windows["future_failure"], axis=1, keepdims=True) & self.predicts_failure
        return pose, np.broadcast_to(np.where(fails, 0.9, 0.1), pose.shape[:2]).astype(np.float32)


@pytest.fixture(scope="module")
def collections(tmp_path_factory):
    paths, data = [], {}
    for seed, (world, n) in enumerate(N_WINDOWS.items()):
        path = tmp_path_factory.mktemp(f"test_{world}")
        data[world] = wall_windows(n, seed).arrays
        write_collection(path, world, data[world])
        paths.append(path)
    return paths, data


@pytest.fixture(scope="module")
def models(collections):
    _, data = collections
    return {
        "fdm": OffsetOracle(0.1),
        "kim": SmallKim(data["plane"]),
        "no_height_scan": OffsetOracle(0.3, predicts_failure=False),
    }


@pytest.fixture(scope="module")
def built_report(collections, models, tmp_path_factory):
    test_dirs, _ = collections
    runs = {tmp_path_factory.mktemp(f"run_{name}"): (name, model) for name, model in models.items()}
    # The FDM run's log: two rounds of two epochs (the training curves figure).
    fdm_run = next(path for path, (name, _) in runs.items() if name == "fdm")
    lines = [{"epoch": e, "round": (e - 1) // 2, "train_loss": 5.0 / e, "val_loss": 6.0 / e, "val_f1": 0.5 + 0.1 * e,
              "val_final_error_m": 1.0 / e, "val_const_vel_final_error_m": 1.4} for e in range(1, 5)]
    (fdm_run / "metrics.jsonl").write_text("".join(json.dumps(line) + "\n" for line in lines))
    # Flags every window; the stand-in run has no checkpoint, so the threshold was fitted on none.
    (fdm_run / "failure_threshold.json").write_text(json.dumps({"threshold": 0.05, "checkpoint_epoch": None}))
    out = tmp_path_factory.mktemp("report")
    args = report.EvalArgs(run=tuple(runs), test=tuple(test_dirs), out=out, batch_size=BATCH_SIZE,
                           examples_per_world=3)
    returned = report.eval_main(args, load_run=runs.__getitem__)
    return out, returned


def test_metrics_json_layout(built_report):
    out, returned = built_report
    written = json.loads((out / "metrics.json").read_text())
    assert written == json.loads(json.dumps(returned))
    assert set(written["worlds"]) == set(N_WINDOWS)
    for world, per_method in written["worlds"].items():
        assert set(per_method) == {"fdm", "kim", "const_vel", "no_height_scan"}
        for m in per_method.values():
            for key in ("final_error_mean", "final_error_std", "final_error_q95", "precision", "recall",
                        "accuracy", "f1"):
                assert key in m
            assert len(m["step_error_mean"]) == HORIZON
            assert m["windows"] == N_WINDOWS[world]


def test_metrics_values_of_constructed_predictions(built_report, collections):
    _, returned = built_report
    _, data = collections
    for world, per_method in returned["worlds"].items():
        fdm = per_method["fdm"]
        assert fdm["final_error_mean"] == pytest.approx(0.1, abs=1e-5)
        assert fdm["final_error_std"] == pytest.approx(0.0, abs=1e-5)
        np.testing.assert_allclose(fdm["step_error_mean"], 0.1, atol=1e-5)
        assert fdm["precision"] == fdm["recall"] == fdm["accuracy"] == fdm["f1"] == 1.0
        assert per_method["no_height_scan"]["recall"] == 0.0
        # Constant velocity: the commanded path, exact until a wall stops the robot.
        pose, _ = ConstantVelocityModel().predict(data[world])
        errors = metrics_lib.position_errors(pose, data[world]["future_pose"])
        assert per_method["const_vel"]["final_error_mean"] == pytest.approx(errors[:, -1].mean(), rel=1e-5)
        assert per_method["const_vel"]["final_error_q95"] == pytest.approx(np.quantile(errors[:, -1], 0.95), rel=1e-5)
        failing = data[world]["future_failure"].any(axis=1)
        assert per_method["const_vel"]["split"]["failing"]["windows"] == int(failing.sum())
        assert per_method["const_vel"]["average_precision"] is None and per_method["const_vel"]["calibration_error"] is None
        assert per_method["const_vel"]["split"]["not_failing"]["mean"] == pytest.approx(
            errors[~failing, -1].mean(), rel=1e-5)


def test_the_intervals_resample_whole_envs_where_the_windows_name_them(collections):
    _, data = collections
    n = N_WINDOWS["plane"]
    arrays = {**data["plane"], "env_id": np.arange(n) // 4}  # 4 windows per env, as a collection has
    windows = InMemoryDataset(arrays, {"platform": "quadruped"})
    results = report.predict_world({"const_vel": ConstantVelocityModel()}, windows, BATCH_SIZE, "plane")
    np.testing.assert_array_equal(results.env_id, arrays["env_id"])
    final = results.errors["const_vel"][:, -1]
    by_env = metrics_lib.method_metrics(results.errors["const_vel"], results.failure_prob["const_vel"],
                                        results.future_failure, groups=results.env_id)
    assert by_env["final_error_mean_ci95"] == pytest.approx(
        stats.bootstrap_interval(n, lambda i: float(final[i].mean()), groups=arrays["env_id"]), rel=1e-6)
    paths, _ = collections
    bare = report.predict_world({"const_vel": ConstantVelocityModel()}, open_dataset(paths[0]), BATCH_SIZE,
                                "plane")
    assert bare.env_id is None  # a test set without env ids: single windows


def test_scores_at_the_fitted_threshold_where_the_run_has_one(built_report, collections):
    out, metrics = built_report
    _, data = collections
    for world, windows in data.items():
        fdm = metrics["worlds"][world]["fdm"]
        failing = metrics_lib.truly_failing(windows["future_failure"])
        # At 0.05 every window is flagged (the oracle scores 0.1 or 0.9): recall 1, precision the base rate.
        assert fdm["fitted"]["threshold"] == 0.05
        assert fdm["fitted"]["recall"] == (1.0 if failing.any() else None)
        assert fdm["fitted"]["precision"] == pytest.approx(failing.mean())
        assert "fitted" not in metrics["worlds"][world]["kim"]
    text = (out / "report.md").read_text()
    assert "## Failure scores at the validation-fitted threshold" in text and "| 2d | fdm | 0.05 |" in text


def test_report_md_has_both_paper_tables(built_report):
    out, _ = built_report
    text = (out / "report.md").read_text()
    assert "paper table methods_env" in text and "paper table model_ablations" in text
    assert text.count("| Env. | Method | Pos. Offset (m) | Paper (m) | Precision (%) |") == 1
    assert text.count("| Env. | Method Variation | Pos. Offset (m) |") == 1
    assert "| plane | Constant Vel. |" in text and "| 2d | Constant Vel. |" in text
    assert "| Ours W/o Height Scan | 0.30 ± 0.00 [0.30, 0.30] | 0.44 ± 0.40 |" in text  # the ablation table's
    # Ours beside the paper's plane figures; the errors are exact here, so the intervals are points.
    assert ("| Ours | **0.10 ± 0.00 [0.10, 0.10]** | 0.13 ± 0.19 | **100.00** | **100.00** | **100.00** | "
            "**1.00 [1.00, 1.00]** | - |") in text
    assert "| 2d | Constant Vel. |" in text and "| 1.33 ± 1.17 |" in text  # the paper beside ours
    # Ablation table, with its own paper figures: the ablation predicts no failures, so Ours' precision has
    # nothing to beat.
    assert ("| Ours | **0.10 ± 0.00 [0.10, 0.10]** | 0.14 ± 0.16 | 100.00 | **100.00** | **100.00** | "
            "**1.00 [1.00, 1.00]** | - |") in text
    # Constant velocity predicts no failures: its scores are dashes, as in the paper.
    assert "| Constant Vel. |" in text and "| - | - | - | - |" in text


def test_a_best_score_of_zero_is_not_bold():
    def method(error, precision):
        return {"final_error_mean": error, "final_error_std": 0.1, "final_error_mean_ci95": None,
                "precision": precision, "recall": None, "accuracy": 0.9, "f1": 0.0, "f1_ci95": None}
    rows = report._table_rows("plane", {"kim": method(0.5, 0.0), "fdm": method(0.3, 0.0)}, ("kim", "fdm"),
                              "methods_env")
    assert "**0.00" not in "".join(rows) and "**0.30" in rows[1] and "**90.00**" in rows[0]  # ties: both bold


def test_every_figure_is_a_readable_png(built_report):
    out, _ = built_report
    names = sorted(p.name for p in out.glob("*.png"))
    assert names == ["failure_prediction.png", "final_error_split.png", "paths_2d.png", "paths_plane.png",
                     "step_error.png", "training_curves.png"]
    text = (out / "report.md").read_text()
    for name in names:
        path = out / name
        assert path.read_bytes()[:8] == PNG_SIGNATURE
        with Image.open(path) as image:
            image.verify()
        pixels = matplotlib.image.imread(path)
        assert pixels.ndim == 3 and min(pixels.shape[:2]) > 200
        assert pixels.std() > 0.01  # something is drawn
        assert f"]({name})" in text


def test_batches_cover_every_window_once_with_one_shape():
    batches = report.batch_indices(37, 16)
    assert {len(idx) for idx, _ in batches} == {16}
    real = np.concatenate([idx[:valid] for idx, valid in batches])
    np.testing.assert_array_equal(real, np.arange(37))
    assert report.batch_indices(5, 16)[0][0].tolist() == [0, 1, 2, 3, 4]


def test_examples_are_half_failing_where_possible():
    rng = np.random.default_rng(0)
    failing = np.zeros(50, bool)
    failing[:10] = True
    idx = report.example_indices(failing, 4, rng)
    assert len(set(idx.tolist())) == 4 and failing[idx].sum() == 2
    assert failing[report.example_indices(failing[10:], 3, rng) + 10].sum() == 0  # none to take
    assert len(report.example_indices(failing[:2], 4, rng)) == 2  # fewer windows than asked


def test_bad_inputs_fail_early_with_their_names(collections, tmp_path):
    test_dirs, _ = collections
    windows = open_dataset(test_dirs[0])
    with pytest.raises(ValueError, match="unknown method names"):
        report.evaluate({"ours_v2": ConstantVelocityModel()}, {"plane": windows}, tmp_path)

    class WrongHorizon:
        def predict(self, batch):
            n = len(batch["commands"])
            return np.zeros((n, 5, 4)), np.zeros((n, 5))

    with pytest.raises(ValueError, match="'fdm' returned future_pose"):
        report.evaluate({"fdm": WrongHorizon()}, {"plane": windows}, tmp_path)
    args = report.EvalArgs(run=(tmp_path / "a", tmp_path / "b"), test=tuple(test_dirs), out=tmp_path)
    with pytest.raises(ValueError, match="both method 'fdm'"):
        report.eval_main(args, load_run=lambda run: ("fdm", ConstantVelocityModel()))

    class WheeledModel(ConstantVelocityModel):
        platform = "wheeled"

    one = report.EvalArgs(run=(tmp_path / "a",), test=tuple(test_dirs), out=tmp_path)
    with pytest.raises(ValueError, match="trained on platform 'wheeled' but --test .* holds 'quadruped'"):
        report.eval_main(one, load_run=lambda run: ("fdm", WheeledModel()))
    assert not (tmp_path / "metrics.json").exists()
