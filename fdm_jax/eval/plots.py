"""Figures of the prediction evaluation (paper: error over the prediction steps, final-step error split
by failing and non-failing windows, predicted paths over the height scan; beyond it: failure
precision-recall and calibration, training curves), rendered off-screen to PNG.

Figures are built on `matplotlib.figure.Figure` with the Agg canvas directly, so no pyplot state or
global backend is touched. Colours are the paper's (`\\definecolor` in the tex source).
"""

from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure
from matplotlib.patches import Patch

from fdm_jax.eval.metrics import FAILURE_THRESHOLD, FINAL_QUANTILE
from fdm_jax.robots.sensors import HeightScanConfig
from fdm_jax.stats import failure_scores

METHOD_LABELS = {
    "const_vel": "Constant Vel.",
    "kim": "Kim et al.",
    "fdm": "Ours",
    "pretrained": "Ours (pretrained)",
    "no_state": "Ours W/o State Obs.",
    "no_proprio": "Ours W/o Proprio. Obs.",
    "no_height_scan": "Ours W/o Height Scan",
}
METHOD_COLORS = {
    "const_vel": (0.588, 0.141, 0.569),
    "kim": (0.655, 0.800, 0.431),
    "fdm": (0.369, 0.506, 0.675),
    "pretrained": (0.153, 0.310, 0.529),
    "no_state": "tab:orange",
    "no_proprio": "tab:brown",
    "no_height_scan": "tab:gray",
}
COMPARED_METHODS = ("const_vel", "kim", "fdm")  # the methods of the paper's comparison figures
COLLISION_COLOR = (0.824, 0.169, 0.149)
TRUE_PATH_COLOR = "black"


def _compared(methods) -> list[str]:
    return [m for m in COMPARED_METHODS if m in methods]


def _world_axes(n_worlds: int, width: float = 4.2, height: float = 3.4) -> tuple[Figure, list]:
    fig = Figure(figsize=(width * n_worlds, height), layout="constrained")
    return fig, list(np.atleast_1d(fig.subplots(1, n_worlds, squeeze=False)[0]))


def step_error_figure(errors: dict[str, dict[str, np.ndarray]], dt_s: float) -> Figure:
    """Position error over the prediction steps, one panel per world.

    Args:
      errors: world -> method -> [N, T] position error, m. Methods outside COMPARED_METHODS are left out.
      dt_s: seconds per prediction step.

    Returns:
      a figure with the median per step as a line and the interquartile range as a band (errors are
      skewed by the few failing windows: a +- std band of every method overlaps the others').
    """
    fig, axes = _world_axes(len(errors))
    for ax, (world, per_method) in zip(axes, errors.items()):
        for method in _compared(per_method):
            err = np.asarray(per_method[method])
            t = dt_s * np.arange(1, err.shape[1] + 1)
            q1, median, q3 = np.percentile(err, [25, 50, 75], axis=0)
            color = METHOD_COLORS[method]
            ax.plot(t, median, marker="o", ms=3, color=color, label=METHOD_LABELS[method])
            ax.fill_between(t, q1, q3, color=color, alpha=0.2, lw=0)
        ax.set_title(world)
        ax.set_xlabel("prediction time (s)")
        ax.set_ylabel("position error (m)")
        ax.set_ylim(bottom=0.0)
        ax.grid(alpha=0.3)
    axes[0].legend(loc="upper left", fontsize="small")
    fig.suptitle("Position error over the prediction horizon (line: median, band: interquartile range)")
    return fig


def training_curves_figure(histories: dict[str, list[dict]]) -> Figure:
    """Per-epoch curves of training runs: loss (training solid, validation dashed), validation final-step
    error (constant velocity dotted) and validation F1.

    Args:
      histories: run label -> its metrics.jsonl lines (`fdm_jax.models.runs.read_history`); lines without
        a validation loss are drawn without it. Rounds of a collect-then-train run are marked by ticks.
    """
    fig = Figure(figsize=(13.0, 3.6), layout="constrained")
    loss_ax, error_ax, f1_ax = fig.subplots(1, 3)
    colors = iter(["tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown", "tab:gray"])
    for label, lines in histories.items():
        if not lines:
            continue
        color = METHOD_COLORS.get(label, None) or next(colors)
        epochs = np.array([line["epoch"] for line in lines])

        def series(key):
            return np.array([line.get(key) for line in lines], float)  # a missing value (None) -> NaN, a gap

        loss_ax.plot(epochs, series("train_loss"), color=color, label=f"{label} training")
        loss_ax.plot(epochs, series("val_loss"), color=color, ls="--", label=f"{label} validation")
        error_ax.plot(epochs, series("val_final_error_m"), color=color, marker="o", ms=2, label=label)
        f1_ax.plot(epochs, series("val_f1"), color=color, marker="o", ms=2, label=label)
        rounds = np.array([line.get("round", 0) for line in lines])
        for epoch in epochs[1:][np.diff(rounds) > 0]:
            for ax in (loss_ax, error_ax, f1_ax):
                ax.axvline(epoch - 0.5, color=color, lw=0.5, alpha=0.4)
    const_vel = [line.get("val_const_vel_final_error_m") for lines in histories.values() for line in lines[:1]]
    if const_vel and const_vel[0] is not None:
        error_ax.axhline(const_vel[0], color=METHOD_COLORS["const_vel"], ls=":", label="const vel")
    for ax, title in ((loss_ax, "loss"), (error_ax, "validation final-step error (m)"), (f1_ax, "validation F1")):
        ax.set_title(title, fontsize="medium")
        ax.set_xlabel("epoch")
        ax.grid(alpha=0.3)
    loss_ax.legend(fontsize="x-small")
    error_ax.legend(fontsize="x-small")
    return fig


def failure_prediction_figure(scores: dict[str, dict[str, np.ndarray]], failing: dict[str, np.ndarray]) -> Figure:
    """Failure prediction per world: precision-recall curves (top, the operating point at FAILURE_THRESHOLD
    marked) and reliability diagrams (bottom: failing share against the mean predicted probability per
    non-empty bin; the diagonal is perfect calibration).

    Args:
      scores: world -> method -> [N] window failure score (`metrics.window_failure_score`); methods that
        predict no failures are left out by the caller.
      failing: world -> [N] bool, the window truly fails.
    """
    from fdm_jax.eval.metrics import calibration, precision_recall_curve

    fig = Figure(figsize=(4.2 * len(scores), 6.8), layout="constrained")
    grid = np.atleast_2d(fig.subplots(2, len(scores), squeeze=False))
    for (pr_ax, cal_ax), (world, per_method) in zip(grid.T, scores.items()):
        actual = failing[world]
        pr_ax.axhline(actual.mean(), color="gray", ls=":", lw=1, label=f"failing share {actual.mean():.2f}")
        for method in [m for m in METHOD_LABELS if m in per_method]:
            score, color = per_method[method], METHOD_COLORS[method]
            curve = precision_recall_curve(score, actual)
            ap = curve["average_precision"]
            label = METHOD_LABELS[method] + ("" if ap is None else f" (AP {ap:.2f})")
            pr_ax.step(curve["recall"], curve["precision"], where="post", color=color, label=label)
            at = failure_scores(score > FAILURE_THRESHOLD, actual)  # the operating point the tables score
            if at["precision"] is not None and at["recall"] is not None:
                pr_ax.plot(at["recall"], at["precision"], marker="o", color=color, ms=6, mec="black")
            reliability = calibration(score, actual)
            filled = [i for i, n in enumerate(reliability["windows"]) if n]
            cal_ax.plot([reliability["predicted"][i] for i in filled], [reliability["observed"][i] for i in filled],
                        color=color, marker="o", ms=3,
                        label=f"{METHOD_LABELS[method]} (ECE {reliability['expected_calibration_error']:.2f})")
        cal_ax.plot([0, 1], [0, 1], color="gray", ls=":", lw=1)
        pr_ax.set_title(world)
        pr_ax.set_xlabel("recall")
        pr_ax.set_ylabel("precision")
        cal_ax.set_xlabel("predicted failure probability (window max)")
        cal_ax.set_ylabel("failing share of windows")
        for ax in (pr_ax, cal_ax):
            ax.set_xlim(0, 1)
            ax.set_ylim(0, 1.02)
            ax.grid(alpha=0.3)
            ax.legend(loc="lower left", fontsize="x-small")
    fig.suptitle(f"Failure prediction: precision-recall (dot: threshold {FAILURE_THRESHOLD}) and calibration")
    return fig


def final_error_split_figure(
    final_errors: dict[str, dict[str, np.ndarray]], failing: dict[str, np.ndarray]
) -> Figure:
    """Final-step position error distributions per world, split by windows that truly fail or not.

    Args:
      final_errors: world -> method -> [N] final-step position error, m.
      failing: world -> [N] bool, the window truly fails at some step.

    Returns:
      a figure of violins (each distribution shown up to its 95 % quantile, as in the paper), the
      methods side by side within each of the groups "failing" and "not failing".
    """
    fig, axes = _world_axes(len(final_errors), width=4.8)
    for ax, (world, per_method) in zip(axes, final_errors.items()):
        methods = _compared(per_method)
        groups = (("failing", np.asarray(failing[world], bool)), ("not failing", ~np.asarray(failing[world], bool)))
        width = 0.8 / max(len(methods), 1)
        for g, (group, mask) in enumerate(groups):
            for m, method in enumerate(methods):
                values = np.asarray(per_method[method])[mask]
                if values.size < 2:
                    continue
                shown = values[values <= np.quantile(values, FINAL_QUANTILE)]
                position = g + (m - (len(methods) - 1) / 2) * width
                parts = ax.violinplot([shown], positions=[position], widths=0.9 * width, showmedians=True)
                for body in parts["bodies"]:
                    body.set_facecolor(METHOD_COLORS[method])
                    body.set_alpha(0.7)
                for name in ("cbars", "cmins", "cmaxes", "cmedians"):
                    parts[name].set_color("black")
                    parts[name].set_linewidth(0.8)
        ax.set_xticks([0, 1])
        ax.set_xlim(-0.5, 1.5)  # both groups stay in view even where one is empty
        ax.set_xticklabels([f"{name}\n(n = {int(mask.sum())})" for name, mask in groups])
        ax.set_title(world)
        ax.set_ylabel("final-step position error (m)")
        ax.set_ylim(bottom=0.0)
        ax.grid(alpha=0.3, axis="y")
    handles = [
        Patch(facecolor=METHOD_COLORS[m], alpha=0.7, label=METHOD_LABELS[m])
        for m in _compared(next(iter(final_errors.values())))
    ]
    axes[0].legend(handles=handles, loc="upper left", fontsize="small")
    fig.suptitle(f"Final-step position error (up to the {FINAL_QUANTILE:.0%} quantile; line: median)")
    return fig


def _scan_extent(cfg: HeightScanConfig) -> tuple[float, float, float, float]:
    """imshow extent (left, right, bottom, top), m: cell centres at the scan's sample points."""
    half = cfg.resolution / 2
    return (cfg.x_range[0] - half, cfg.x_range[1] + half, cfg.y_range[0] - half, cfg.y_range[1] + half)


def _fit_view(ax, extent: tuple[float, float, float, float], paths: list[np.ndarray], margin: float = 0.2) -> None:
    """Shows the whole scan and every path (paths may leave the scan: 5 s at 1.5 m/s is 7.5 m)."""
    points = np.concatenate([np.asarray(p).reshape(-1, 2) for p in paths] + [np.reshape(extent, (2, 2)).T])
    ax.set_xlim(points[:, 0].min() - margin, points[:, 0].max() + margin)
    ax.set_ylim(points[:, 1].min() - margin, points[:, 1].max() + margin)


def example_paths_figure(
    world: str,
    height_scan: np.ndarray,
    true_pose: np.ndarray,
    true_failure: np.ndarray,
    predictions: dict[str, tuple[np.ndarray, np.ndarray]],
    scan_cfg: HeightScanConfig = HeightScanConfig(),
) -> Figure:
    """Predicted and true paths of a few windows drawn over their height scans (base frame at t0).

    Args:
      world: the test world's name (title).
      height_scan: [K, 60, 46] rows = y, cols = x (see `HeightScanConfig`), terrain z + 0.5 - base z, m.
      true_pose: [K, T, >=2] true (x, y, ...), m; true_failure: [K, T] bool labels.
      predictions: method -> (pose [K, T, >=2], failure_prob [K, T]); methods outside COMPARED_METHODS
        are left out. Steps whose predicted probability exceeds the threshold are drawn as crosses in
        the collision colour.

    Returns:
      a figure with one panel per window; the scan in grey levels, high (walls, no hit) dark.
    """
    n = height_scan.shape[0]
    fig = Figure(figsize=(4.0 * n + 1.0, 4.4), layout="constrained")
    axes = np.atleast_1d(fig.subplots(1, n, squeeze=False)[0])
    extent = _scan_extent(scan_cfg)
    image = None
    for k, ax in enumerate(axes):
        image = ax.imshow(height_scan[k], origin="lower", extent=extent, cmap="gray_r",
                          vmin=scan_cfg.clip[0], vmax=scan_cfg.clip[1], interpolation="nearest")
        start = np.zeros((1, 2))
        true_xy = np.concatenate([start, true_pose[k, :, :2]])
        # Dashed and on top, so the true path stays visible under accurate predictions.
        ax.plot(true_xy[:, 0], true_xy[:, 1], color=TRUE_PATH_COLOR, lw=1.5, ls="--", marker="o", ms=3,
                zorder=5, label="true path")
        for method in _compared(predictions):
            pose, prob = predictions[method]
            xy = np.concatenate([start, np.asarray(pose)[k, :, :2]])
            ax.plot(xy[:, 0], xy[:, 1], color=METHOD_COLORS[method], lw=1.6, marker="o", ms=3,
                    label=METHOD_LABELS[method])
            risky = np.asarray(prob)[k] > FAILURE_THRESHOLD
            ax.plot(xy[1:][risky, 0], xy[1:][risky, 1], linestyle="none", marker="X", ms=7,
                    color=COLLISION_COLOR, markeredgecolor=METHOD_COLORS[method])
        _fit_view(ax, extent, [line.get_xydata() for line in ax.get_lines()])
        fails = np.flatnonzero(np.asarray(true_failure[k], bool))
        outcome = f"fails in step {fails[0] + 1}" if fails.size else "no failure"
        ax.set_title(f"{world}: window {k + 1} (true: {outcome})", fontsize="medium")
        ax.set_xlabel("x, base frame at t0 (m)")
        ax.set_ylabel("y, base frame at t0 (m)")
        ax.set_aspect("equal")
        ax.grid(alpha=0.3)
    handles, labels = axes[0].get_legend_handles_labels()
    handles.append(axes[0].plot([], [], linestyle="none", marker="X", ms=7, color=COLLISION_COLOR)[0])
    labels.append(f"predicted failure (p > {FAILURE_THRESHOLD})")
    fig.legend(handles, labels, loc="outside lower center", ncol=len(labels), fontsize="small")
    fig.colorbar(image, ax=list(axes), label="height scan: terrain z + 0.5 - base z (m)", shrink=0.8)
    return fig
