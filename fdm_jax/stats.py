"""Statistics shared by training, evaluation and the planning benchmark: failure scores and 95 % intervals.

Host-side numpy, at the bottom of the layers (core), so that every stage scores the same way.
"""

from __future__ import annotations

import numpy as np

BOOTSTRAP_SAMPLES = 1000
CI_QUANTILES = (0.025, 0.975)  # 95 % intervals
WILSON_Z = 1.959964  # the standard normal's 97.5 % quantile


def bootstrap_interval(n: int, statistic, samples: int = BOOTSTRAP_SAMPLES, seed: int = 0,
                       groups: np.ndarray | None = None) -> list[float] | None:
    """95 % percentile-bootstrap interval [lo, hi] of statistic(indices) over n windows resampled with
    replacement; None where the statistic is undefined (None) in half the resamples or more.

    groups: [n] cluster ids, e.g. each window's env. An env's windows overlap in time and share its
    terrain, so they are not independent draws: whole clusters are resampled (as many as there are),
    which widens the interval by what the windows of one cluster have in common. None: single windows."""
    rng = np.random.default_rng(seed)
    if groups is None:
        values = [statistic(rng.integers(0, n, n)) for _ in range(samples)]
    else:
        if len(groups) != n:
            raise ValueError(f"groups holds {len(groups)} ids for {n} windows: give one per window")
        groups = np.asarray(groups)
        order = np.argsort(groups, kind="stable")
        members = np.split(order, np.flatnonzero(np.diff(groups[order])) + 1)
        values = [statistic(np.concatenate([members[k] for k in rng.integers(0, len(members), len(members))]))
                  for _ in range(samples)]
    values = [v for v in values if v is not None]
    if len(values) < samples / 2:
        return None
    lo, hi = np.quantile(values, CI_QUANTILES)
    return [float(lo), float(hi)]


def wilson_interval(successes: int, n: int, z: float = WILSON_Z) -> list[float] | None:
    """95 % Wilson score interval [lo, hi] of a success rate; None for n = 0."""
    if n == 0:
        return None
    p = successes / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return [float(max(0.0, centre - half)), float(min(1.0, centre + half))]


def _ratio(numerator: int, denominator: int) -> float | None:
    """numerator / denominator, None where it is undefined (no cases)."""
    return float(numerator) / denominator if denominator else None


def failure_scores(predicted: np.ndarray, actual: np.ndarray) -> dict:
    """Binary scores of window-level failure predictions (positive = failing).

    Args:
      predicted, actual: [N] bool.

    Returns:
      `scores_from_counts` of the window counts.
    """
    predicted, actual = np.asarray(predicted, bool), np.asarray(actual, bool)
    return scores_from_counts(tp=int(np.sum(predicted & actual)), fp=int(np.sum(predicted & ~actual)),
                              tn=int(np.sum(~predicted & ~actual)), fn=int(np.sum(~predicted & actual)))


def scores_from_counts(tp: int, fp: int, tn: int, fn: int) -> dict:
    """precision, recall, accuracy, f1 (fractions in [0, 1]; None where the denominator is 0: precision without
    predicted failures, recall without true ones, F1 with neither) and the counts tp, fp, tn, fn."""
    return {
        "precision": _ratio(tp, tp + fp),
        "recall": _ratio(tp, tp + fn),
        "accuracy": _ratio(tp + tn, tp + fp + tn + fn),
        "f1": _ratio(2 * tp, 2 * tp + fp + fn),
        "tp": tp, "fp": fp, "tn": tn, "fn": fn,
    }
