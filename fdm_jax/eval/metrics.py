"""Prediction metrics of one method on one test world (paper, Sec. Experiments: tables methods_env and
model_ablations, figures of the error over the prediction steps and of the final-step error).

Position error: the Euclidean xy distance between the predicted and the true pose at each prediction
step, base frame at t0, m. Failure: a window is predicted failing if any step's probability exceeds
`FAILURE_THRESHOLD`, and truly failing if any step's label is set; precision, recall, accuracy and F1
pool all windows of the world (a positive is a failing window). Everything here is host-side numpy.
"""

from __future__ import annotations

import numpy as np

from fdm_jax.stats import bootstrap_interval, failure_scores

FAILURE_THRESHOLD = 0.5  # docs/reference.md, Model: "in collision" if any step's probability exceeds 0.5
FINAL_QUANTILE = 0.95  # the paper's final-error figures stop at the 95 % quantile
def position_errors(pred_pose: np.ndarray, true_pose: np.ndarray) -> np.ndarray:
    """pred_pose, true_pose [N, T, >=2] (x, y, ...) m -> xy distance [N, T] m."""
    pred_pose, true_pose = np.asarray(pred_pose), np.asarray(true_pose)
    if pred_pose.shape[:-1] != true_pose.shape[:-1] or pred_pose.shape[-1] < 2:
        raise ValueError(f"predicted poses {pred_pose.shape} do not match the true poses {true_pose.shape}")
    return np.linalg.norm(pred_pose[..., :2] - true_pose[..., :2], axis=-1)


def predicted_failing(failure_prob: np.ndarray, threshold: float = FAILURE_THRESHOLD) -> np.ndarray:
    """failure_prob [N, T] -> [N] bool: some step's probability exceeds the threshold."""
    return np.any(np.asarray(failure_prob) > threshold, axis=-1)


def truly_failing(future_failure: np.ndarray) -> np.ndarray:
    """future_failure [N, T] bool labels -> [N] bool: the window fails at some step."""
    return np.any(np.asarray(future_failure, bool), axis=-1)


def window_failure_score(failure_prob: np.ndarray) -> np.ndarray:
    """failure_prob [N, T] -> [N]: the window's highest step probability (what `predicted_failing` thresholds)."""
    return np.max(np.asarray(failure_prob, np.float64), axis=-1)


def precision_recall_curve(score: np.ndarray, actual: np.ndarray) -> dict:
    """The precision-recall curve of window scores [N] against true labels [N] bool, one point per distinct
    score taken as the threshold (a window is predicted failing at score >= threshold), from the highest:
    {"threshold", "precision", "recall"} lists, and "average_precision" (the step-wise area, as
    scikit-learn computes it; None without a failing window)."""
    score, actual = np.asarray(score, np.float64), np.asarray(actual, bool)
    order = np.argsort(-score, kind="stable")
    score, actual = score[order], actual[order]
    last = np.r_[np.flatnonzero(np.diff(score)), score.size - 1]  # the last window of each distinct score
    true_pos = np.cumsum(actual)[last]
    precision = true_pos / (last + 1)
    positives = int(actual.sum())
    recall = true_pos / positives if positives else np.zeros_like(precision)
    ap = float(np.sum(np.diff(np.r_[0.0, recall]) * precision)) if positives else None
    return {"threshold": score[last].tolist(), "precision": precision.tolist(), "recall": recall.tolist(),
            "average_precision": ap}


def f1_optimal_threshold(score: np.ndarray, actual: np.ndarray) -> tuple[float, float] | None:
    """(threshold, F1): the threshold on window scores [N] (`window_failure_score`) with the highest F1
    against labels [N] bool (ties: the highest threshold), None without a failing window. It lies halfway
    between the lowest score it flags and the next lower one, so `predicted_failing` (score > threshold)
    flags the same windows. A cut that would flag windows scored exactly 0 cannot be written so, and is
    left out."""
    curve = precision_recall_curve(score, actual)
    if curve["average_precision"] is None:
        return None
    p, r, t = (np.asarray(curve[k]) for k in ("precision", "recall", "threshold"))
    f1 = np.where((p + r > 0) & (t > 0), 2 * p * r / np.maximum(p + r, 1e-12), -1.0)
    best = int(np.argmax(f1))
    if f1[best] < 0:
        return None  # every window scored 0: no threshold flags any of them
    below = t[best + 1] if best + 1 < len(t) else 0.0
    return float((t[best] + below) / 2), float(f1[best])


CALIBRATION_BINS = 10


def calibration(score: np.ndarray, actual: np.ndarray, bins: int = CALIBRATION_BINS) -> dict:
    """Reliability of window scores [N] as probabilities of the true labels [N] bool, in `bins` equal-width
    bins of [0, 1]: per bin "predicted" (mean score), "observed" (failing share) and "windows" (None for
    an empty bin's means), and "expected_calibration_error", the window-weighted mean |predicted - observed|."""
    score, actual = np.asarray(score, np.float64), np.asarray(actual, bool)
    which = np.minimum((score * bins).astype(int), bins - 1)
    counts = np.bincount(which, minlength=bins)
    with np.errstate(invalid="ignore", divide="ignore"):
        predicted = np.bincount(which, score, bins) / counts
        observed = np.bincount(which, actual.astype(float), bins) / counts
    filled = counts > 0
    ece = float(np.sum(counts[filled] * np.abs(predicted[filled] - observed[filled])) / max(score.size, 1))
    return {"predicted": [float(v) if f else None for v, f in zip(predicted, filled)],
            "observed": [float(v) if f else None for v, f in zip(observed, filled)],
            "windows": counts.tolist(), "expected_calibration_error": ece}


def error_summary(errors: np.ndarray, quantile: float = FINAL_QUANTILE) -> dict:
    """errors [N] m -> mean, std (population) and the `quantile` quantile in m, and windows = N.

    Statistics of an empty set are None.
    """
    errors = np.asarray(errors, np.float64)
    if errors.size == 0:
        return {"mean": None, "std": None, "q95": None, "windows": 0}
    return {
        "mean": float(np.mean(errors)),
        "std": float(np.std(errors)),
        "q95": float(np.quantile(errors, quantile)),
        "windows": int(errors.size),
    }


# What splits the error (issue: what limits the model): thresholds on the window's commands.
COMMAND_CHANGE = 0.3  # norm of (vx, vy, yaw rate) between the command before t0 and the first one after
TURNING_RATE = 0.3  # rad/s, mean |commanded yaw rate| over the horizon
SPEED_BINS = (("slow", 0.0, 0.5), ("medium", 0.5, 1.0), ("fast", 1.0, np.inf))  # mean commanded speed, m/s


def window_kinds(commands: np.ndarray, previous_command: np.ndarray) -> dict[str, np.ndarray]:
    """Masks [N] of the kinds of window the error is broken down by.

    Args:
      commands: [N, T, 3] the commands of the horizon (vx, vy, yaw rate).
      previous_command: [N, 3] the command in force just before t0 (the newest history proprioception's
        command part).
    """
    commands, previous_command = np.asarray(commands), np.asarray(previous_command)
    change = np.linalg.norm(commands[:, 0] - previous_command, axis=-1) > COMMAND_CHANGE
    turning = np.abs(commands[..., 2]).mean(axis=1) > TURNING_RATE
    speed = np.linalg.norm(commands[..., :2], axis=-1).mean(axis=1)
    kinds = {"command_change": change, "steady_command": ~change, "turning": turning, "straight": ~turning}
    kinds.update({name: (speed >= lo) & (speed < hi) for name, lo, hi in SPEED_BINS})
    return kinds


def method_metrics(errors: np.ndarray, failure_prob: np.ndarray, future_failure: np.ndarray,
                   kinds: dict[str, np.ndarray] | None = None, fitted_threshold: float | None = None,
                   groups: np.ndarray | None = None) -> dict:
    """All metrics of one method on one world.

    Args:
      errors: [N, T] position error per window and prediction step, m (`position_errors`).
      failure_prob: [N, T] predicted failure probability per step.
      future_failure: [N, T] bool true labels.
      groups: [N] each window's env: the bootstrap intervals resample whole envs (`bootstrap_interval`);
        None resamples single windows.

    Returns:
      dict with final_error_mean, final_error_std, final_error_q95 (m, last step), step_error_mean and
      step_error_std ([T] m), precision, recall, accuracy, f1 (see `failure_scores`), average_precision
      (`precision_recall_curve`) and calibration_error (`calibration`, expected), the 95 % bootstrap
      intervals final_error_mean_ci95 and f1_ci95 ([lo, hi] or None), windows (N), and
      split: {"failing": ..., "not_failing": ...} final-error summaries (`error_summary`) of the windows
      that truly fail and that do not; with `kinds` (`window_kinds`) also breakdown: {kind: summary} over
      the non-failing windows of each kind; with `fitted_threshold` (`fdm_jax.eval.threshold`) also
      fitted: {threshold, precision, recall, accuracy, f1, f1_ci95} of the windows flagged at that threshold.
    """
    errors = np.asarray(errors, np.float64)
    if errors.ndim != 2 or errors.shape[0] == 0:
        raise ValueError(f"errors must be [N > 0, T], got shape {errors.shape}: the test set holds no windows")
    if np.asarray(failure_prob).shape != errors.shape or np.asarray(future_failure).shape != errors.shape:
        raise ValueError(
            f"failure_prob {np.shape(failure_prob)} and future_failure {np.shape(future_failure)} "
            f"must match errors {errors.shape}"
        )
    final = errors[:, -1]
    failing = truly_failing(future_failure)
    summary = error_summary(final)
    window_score = window_failure_score(failure_prob)
    n = errors.shape[0]
    return {
        "final_error_mean": summary["mean"],
        "final_error_mean_ci95": bootstrap_interval(n, lambda i: float(final[i].mean()), groups=groups),
        "final_error_std": summary["std"],
        "final_error_q95": summary["q95"],
        "step_error_mean": np.mean(errors, axis=0).tolist(),
        "step_error_std": np.std(errors, axis=0).tolist(),
        **_scores_at(FAILURE_THRESHOLD, failure_prob, failing, groups),
        "average_precision": precision_recall_curve(window_score, failing)["average_precision"],
        "calibration_error": calibration(window_score, failing)["expected_calibration_error"],
        "windows": int(errors.shape[0]),
        "split": {
            "failing": error_summary(final[failing]),
            "not_failing": error_summary(final[~failing]),
        },
        **({"breakdown": {name: error_summary(final[mask & ~failing]) for name, mask in kinds.items()}}
           if kinds is not None else {}),
        **({"fitted": {"threshold": fitted_threshold,
                       **_scores_at(fitted_threshold, failure_prob, failing, groups)}}
           if fitted_threshold is not None else {}),
    }


def _scores_at(threshold: float, failure_prob: np.ndarray, failing: np.ndarray,
               groups: np.ndarray | None) -> dict:
    """precision, recall, accuracy, f1 and f1_ci95 (95 % bootstrap over `groups`) of the windows flagged at
    threshold."""
    predicted = predicted_failing(failure_prob, threshold)
    scores = failure_scores(predicted, failing)
    return {**{name: scores[name] for name in ("precision", "recall", "accuracy", "f1")},
            "f1_ci95": bootstrap_interval(len(failing), lambda i: failure_scores(predicted[i], failing[i])["f1"],
                                          groups=groups)}


def paired_difference(errors_a: np.ndarray, errors_b: np.ndarray, failure_prob_a: np.ndarray | None,
                      failure_prob_b: np.ndarray | None, future_failure: np.ndarray,
                      groups: np.ndarray | None = None, mask: np.ndarray | None = None) -> dict:
    """Method A against method B on the same windows: the differences of their mean final-step error (A - B,
    m, and relative, A / B - 1, None where B's is 0) and of their F1 at `FAILURE_THRESHOLD` (None where either predicts no
    failures), each with a 95 % bootstrap interval that resamples the same windows (whole envs with
    `groups`) for both, so what the windows have in common cancels. A difference whose interval holds 0 is
    a tie.

    errors_a, errors_b: [N, T] m; failure_prob_a, failure_prob_b: [N, T] or None; future_failure: [N, T]
    bool; mask: [N] bool, the windows to compare (default all).
    """
    keep = np.ones(len(errors_a), bool) if mask is None else np.asarray(mask, bool)
    final_a = np.asarray(errors_a, np.float64)[keep, -1]
    final_b = np.asarray(errors_b, np.float64)[keep, -1]
    groups = None if groups is None else np.asarray(groups)[keep]
    n = len(final_a)

    def relative(i):  # undefined where B's error is 0 (B is exact)
        return None if final_b[i].mean() == 0 else float(final_a[i].mean() / final_b[i].mean() - 1.0)

    if n == 0:
        return {"windows": 0, "error_difference_m": None, "error_difference_ci95": None,
                "relative_difference": None, "relative_difference_ci95": None, "f1_difference": None,
                "f1_difference_ci95": None}
    result = {
        "windows": n,
        "error_difference_m": float(final_a.mean() - final_b.mean()),
        "error_difference_ci95": bootstrap_interval(n, lambda i: float(final_a[i].mean() - final_b[i].mean()),
                                                    groups=groups),
        "relative_difference": relative(np.arange(n)),
        "relative_difference_ci95": bootstrap_interval(n, relative, groups=groups),
        "f1_difference": None, "f1_difference_ci95": None,
    }
    if failure_prob_a is not None and failure_prob_b is not None:
        failing = truly_failing(np.asarray(future_failure)[keep])
        flagged_a = predicted_failing(np.asarray(failure_prob_a)[keep])
        flagged_b = predicted_failing(np.asarray(failure_prob_b)[keep])

        def f1_difference(i):
            f1_a, f1_b = failure_scores(flagged_a[i], failing[i])["f1"], failure_scores(flagged_b[i], failing[i])["f1"]
            return None if f1_a is None or f1_b is None else f1_a - f1_b

        result["f1_difference"] = f1_difference(np.arange(n))
        result["f1_difference_ci95"] = bootstrap_interval(n, f1_difference, groups=groups)
    return result


def interval_excludes_zero(interval: list[float] | None) -> bool:
    """Whether a difference's 95 % interval [lo, hi] lies on one side of 0 (else the difference is a tie)."""
    return interval is not None and (interval[0] > 0 or interval[1] < 0)
