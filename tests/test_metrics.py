"""Prediction metrics on constructed predictions with known answers."""

import numpy as np
import pytest

from fdm_jax import stats
from fdm_jax.eval import metrics


def test_position_error_is_xy_distance_ignoring_heading():
    true = np.zeros((1, 2, 4))
    pred = np.array([[[3.0, 4.0, 1.0, 0.0], [0.0, -2.0, 0.0, -1.0]]])
    np.testing.assert_allclose(metrics.position_errors(pred, true), [[5.0, 2.0]])


def test_position_error_rejects_mismatched_shapes():
    with pytest.raises(ValueError, match="do not match"):
        metrics.position_errors(np.zeros((2, 10, 4)), np.zeros((2, 9, 4)))


def test_a_window_fails_if_any_step_exceeds_the_threshold():
    prob = np.array([
        [0.1, 0.2, 0.51, 0.0],  # one step above 0.5
        [0.5, 0.5, 0.5, 0.5],  # never strictly above
        [0.0, 0.0, 0.0, 0.9],  # the last step
    ])
    np.testing.assert_array_equal(metrics.predicted_failing(prob), [True, False, True])
    np.testing.assert_array_equal(metrics.truly_failing(prob > 0.5), [True, False, True])


def test_failure_scores_on_known_counts():
    # 3 true positives, 1 false positive, 2 false negatives, 4 true negatives.
    predicted = np.array([1, 1, 1, 1, 0, 0, 0, 0, 0, 0], bool)
    actual = np.array([1, 1, 1, 0, 1, 1, 0, 0, 0, 0], bool)
    scores = stats.failure_scores(predicted, actual)
    assert (scores["tp"], scores["fp"], scores["fn"], scores["tn"]) == (3, 1, 2, 4)
    assert scores["precision"] == pytest.approx(0.75)
    assert scores["recall"] == pytest.approx(0.6)
    assert scores["accuracy"] == pytest.approx(0.7)
    assert scores["f1"] == pytest.approx(2 * 0.75 * 0.6 / (0.75 + 0.6))


def test_undefined_scores_are_none():
    never = np.zeros(4, bool)
    some = np.array([1, 0, 0, 0], bool)
    no_prediction = stats.failure_scores(never, some)
    assert no_prediction["precision"] is None
    assert no_prediction["recall"] == 0.0 and no_prediction["f1"] == 0.0
    assert no_prediction["accuracy"] == pytest.approx(0.75)
    nothing_at_all = stats.failure_scores(never, never)
    assert nothing_at_all["recall"] is None and nothing_at_all["f1"] is None
    assert nothing_at_all["accuracy"] == 1.0


def test_error_summary_quantile_mean_std():
    errors = np.arange(101, dtype=float)  # 0, 1, ..., 100 m
    summary = metrics.error_summary(errors)
    assert summary["mean"] == pytest.approx(50.0)
    assert summary["std"] == pytest.approx(np.sqrt((101**2 - 1) / 12))
    assert summary["q95"] == pytest.approx(95.0)
    assert summary["windows"] == 101
    assert metrics.error_summary(np.zeros(0)) == {"mean": None, "std": None, "q95": None, "windows": 0}


def test_method_metrics_on_constructed_predictions():
    horizon = 10
    n_fail, n_pass = 4, 6
    steps = np.arange(1, horizon + 1) * 0.1
    # Failing windows err twice as much as passing ones, growing linearly over the steps.
    errors = np.concatenate([np.tile(2 * steps, (n_fail, 1)), np.tile(steps, (n_pass, 1))])
    labels = np.zeros((n_fail + n_pass, horizon), bool)
    labels[:n_fail, 5:] = True
    prob = np.zeros((n_fail + n_pass, horizon))
    prob[:3, 7] = 0.9  # 3 of the 4 failing windows found
    prob[n_fail, 2] = 0.8  # one false alarm

    m = metrics.method_metrics(errors, prob, labels)

    final = np.concatenate([np.full(n_fail, 2.0), np.full(n_pass, 1.0)])
    assert m["final_error_mean"] == pytest.approx(final.mean())
    assert m["final_error_std"] == pytest.approx(final.std())
    assert m["final_error_q95"] == pytest.approx(2.0)
    np.testing.assert_allclose(m["step_error_mean"], steps * (2 * n_fail + n_pass) / (n_fail + n_pass))
    assert len(m["step_error_std"]) == horizon
    assert m["precision"] == pytest.approx(0.75)
    assert m["recall"] == pytest.approx(0.75)
    assert m["accuracy"] == pytest.approx(0.8)
    assert m["f1"] == pytest.approx(0.75)
    assert m["windows"] == n_fail + n_pass
    assert m["split"]["failing"]["mean"] == pytest.approx(2.0)
    assert m["split"]["failing"]["windows"] == n_fail
    assert m["split"]["not_failing"]["mean"] == pytest.approx(1.0)
    assert m["split"]["not_failing"]["std"] == pytest.approx(0.0)


def test_method_metrics_rejects_empty_and_mismatched_inputs():
    with pytest.raises(ValueError, match="no windows"):
        metrics.method_metrics(np.zeros((0, 10)), np.zeros((0, 10)), np.zeros((0, 10), bool))
    with pytest.raises(ValueError, match="must match"):
        metrics.method_metrics(np.zeros((3, 10)), np.zeros((3, 9)), np.zeros((3, 10), bool))


def test_wilson_interval_matches_the_formula_and_stays_in_0_1():
    np.testing.assert_allclose(stats.wilson_interval(7, 16), [0.2310, 0.6682], atol=1e-4)
    lo, hi = stats.wilson_interval(0, 16)
    assert lo == 0.0 and hi == pytest.approx(0.1936, abs=1e-4)
    assert stats.wilson_interval(16, 16)[1] == 1.0 and stats.wilson_interval(0, 0) is None


def test_bootstrap_interval_of_a_mean_shrinks_like_one_over_root_n():
    rng = np.random.default_rng(0)
    small, large = rng.normal(1.0, 1.0, 100), rng.normal(1.0, 1.0, 10_000)
    lo, hi = stats.bootstrap_interval(len(small), lambda i: float(small[i].mean()))
    assert lo < small.mean() < hi and hi - lo == pytest.approx(2 * 1.96 / 10, rel=0.25)
    lo_l, hi_l = stats.bootstrap_interval(len(large), lambda i: float(large[i].mean()), samples=200)
    assert (hi_l - lo_l) < (hi - lo) / 5
    assert stats.bootstrap_interval(10, lambda i: None) is None  # undefined statistic: no interval


def test_a_clustered_bootstrap_resamples_whole_envs():
    """Windows of one env share its offset: resampling single windows would count each env 20 times."""
    rng = np.random.default_rng(1)
    env = np.repeat(np.arange(50), 20)
    values = rng.normal(0.0, 1.0, 50)[env] + rng.normal(0.0, 0.1, len(env))
    lo_w, hi_w = stats.bootstrap_interval(len(values), lambda i: float(values[i].mean()))
    lo_e, hi_e = stats.bootstrap_interval(len(values), lambda i: float(values[i].mean()), groups=env)
    assert hi_e - lo_e == pytest.approx(2 * 1.96 * values.reshape(50, 20).mean(1).std() / np.sqrt(50), rel=0.25)
    assert hi_e - lo_e > 3 * (hi_w - lo_w)
    seen = []
    stats.bootstrap_interval(len(values), lambda i: seen.append(i) or 0.0, samples=3, groups=env)
    assert all(len(i) == len(env) and np.all(np.bincount(env[i], minlength=50) % 20 == 0) for i in seen)
    with pytest.raises(ValueError, match="one per window"):
        stats.bootstrap_interval(10, lambda i: 0.0, groups=env)


def test_window_kinds_split_by_command_change_turning_and_speed():
    commands = np.zeros((4, 10, 3))
    commands[0, :, 0] = 1.2  # fast, straight, the same command as before t0
    commands[1, :, 2] = 0.8  # turning on the spot (slow)
    commands[2, :, 0] = 0.7  # medium speed, after a change from standing
    commands[3, :, 0] = 0.2
    previous = np.array([[1.2, 0.0, 0.0], [0.0, 0.0, 0.8], [0.0, 0.0, 0.0], [0.2, 0.0, 0.0]])
    kinds = metrics.window_kinds(commands, previous)
    np.testing.assert_array_equal(kinds["command_change"], [False, False, True, False])
    np.testing.assert_array_equal(kinds["turning"], [False, True, False, False])
    np.testing.assert_array_equal(kinds["fast"], [True, False, False, False])
    np.testing.assert_array_equal(kinds["medium"], [False, False, True, False])
    np.testing.assert_array_equal(kinds["slow"], [False, True, False, True])
    errors = np.tile(np.arange(4.0)[:, None], (1, 10))
    m = metrics.method_metrics(errors, np.zeros((4, 10)), np.zeros((4, 10), bool), kinds)
    assert m["breakdown"]["slow"] == {"mean": 2.0, "std": 1.0, "q95": pytest.approx(2.9), "windows": 2}


def test_f1_optimal_threshold_on_a_worked_example():
    # Thresholds 0.9 / 0.8 / 0.7 / 0.6 give F1 2/3, 1/2, 4/5, 2/3: the best flags the top three windows and
    # lies halfway to the fourth, so `predicted_failing` (score > threshold) flags the same ones.
    score, actual = np.array([0.9, 0.8, 0.7, 0.6]), np.array([True, False, True, False])
    threshold, f1 = metrics.f1_optimal_threshold(score, actual)
    assert threshold == pytest.approx(0.65) and f1 == pytest.approx(0.8)
    np.testing.assert_array_equal(metrics.predicted_failing(score[:, None], threshold), [True, True, True, False])
    assert metrics.f1_optimal_threshold(score, np.zeros(4, bool)) is None
    # Flagging the windows scored 0 as well (F1 0.8) is no threshold `predicted_failing` can apply.
    zeros, labels = np.array([0.4, 0.0, 0.0]), np.array([True, True, False])
    assert metrics.f1_optimal_threshold(zeros, labels) == pytest.approx((0.2, 2 / 3))
    assert metrics.f1_optimal_threshold(np.zeros(3), labels) is None


def test_precision_recall_curve_and_average_precision_on_a_worked_example():
    curve = metrics.precision_recall_curve(np.array([0.9, 0.8, 0.7, 0.6]), np.array([True, False, True, False]))
    assert curve["threshold"] == [0.9, 0.8, 0.7, 0.6]
    assert curve["precision"] == pytest.approx([1.0, 0.5, 2 / 3, 0.5])
    assert curve["recall"] == pytest.approx([0.5, 0.5, 1.0, 1.0])
    assert curve["average_precision"] == pytest.approx(0.5 * 1.0 + 0.5 * 2 / 3)  # scikit-learn's value
    tied = metrics.precision_recall_curve(np.array([0.5, 0.5]), np.array([True, False]))
    assert tied["precision"] == [0.5] and tied["recall"] == [1.0], "tied scores are one threshold"
    assert metrics.precision_recall_curve(np.array([0.3]), np.array([False]))["average_precision"] is None


def test_calibration_bins_and_expected_calibration_error():
    score = np.array([0.05, 0.05, 0.95, 0.95, 0.95, 1.0])
    actual = np.array([False, False, True, True, False, True])
    cal = metrics.calibration(score, actual, bins=10)
    assert cal["windows"][0] == 2 and cal["windows"][9] == 4 and sum(cal["windows"]) == 6
    assert cal["predicted"][0] == pytest.approx(0.05) and cal["observed"][0] == 0.0
    assert cal["predicted"][9] == pytest.approx(0.9625) and cal["observed"][9] == 0.75
    assert cal["predicted"][5] is None, "an empty bin has no means"
    assert cal["expected_calibration_error"] == pytest.approx((2 * 0.05 + 4 * 0.2125) / 6)
    perfect = metrics.calibration(np.array([0.0, 1.0]), np.array([False, True]))
    assert perfect["expected_calibration_error"] == 0.0


def test_paired_difference_cancels_what_the_windows_share():
    rng = np.random.default_rng(0)
    hard = rng.exponential(1.0, (200, 1)) * np.ones((1, 10))  # window difficulty, shared by both methods
    a, b = 0.9 * hard, hard
    envs = np.repeat(np.arange(20), 10)
    labels = np.zeros((200, 10), bool)
    d = metrics.paired_difference(a, b, None, None, labels, groups=envs)
    assert d["windows"] == 200
    assert d["error_difference_m"] == pytest.approx(-0.1 * hard[:, -1].mean())
    assert d["relative_difference"] == pytest.approx(-0.1)
    assert d["relative_difference_ci95"] == pytest.approx([-0.1, -0.1])  # paired: no spread at all
    assert metrics.interval_excludes_zero(d["error_difference_ci95"])
    assert d["f1_difference"] is None
    same = metrics.paired_difference(b, b, None, None, labels, groups=envs)
    assert same["error_difference_ci95"] == [0.0, 0.0] and not metrics.interval_excludes_zero(same["error_difference_ci95"])


def test_paired_difference_of_f1_and_on_a_subset():
    labels = np.zeros((8, 3), bool)
    labels[:4, -1] = True
    right = np.where(labels, 0.9, 0.1)
    wrong = np.full((8, 3), 0.9)
    errors = np.ones((8, 3))
    d = metrics.paired_difference(errors, errors, right, wrong, labels)
    assert d["f1_difference"] == pytest.approx(1.0 - 2 * 4 / (2 * 4 + 4))
    sub = metrics.paired_difference(errors, 2 * errors, right, wrong, labels, mask=~labels.any(axis=1))
    assert sub["windows"] == 4 and sub["error_difference_m"] == pytest.approx(-1.0)
    assert metrics.paired_difference(errors, errors, None, None, labels, mask=np.zeros(8, bool))["windows"] == 0
