"""The prediction evaluation: every method on every test world, then metrics.json, report.md and plots.

`evaluate` is the library entry point (models and opened datasets in, metrics out); `eval_main` is the
CLI's (`python -m fdm_jax eval --run RUN [--run ...] --test DIR [--test ...] --out REPORT_DIR`).

REPORT_DIR/
  metrics.json          {"worlds": {W: {METHOD: {final_error_mean, final_error_std, final_error_q95,
                        step_error_mean [T], step_error_std [T], precision, recall, accuracy, f1,
                        windows, split: {failing, not_failing}}}},
                        "paired": {W: {"A_vs_B": `metrics.paired_difference`, with not_failing}}}
                        (metres; scores as fractions, null where undefined); written last
  report.md             the paper's tables methods_env and model_ablations, and the error split
  step_error.png        error over the prediction steps per world
  final_error_split.png final-step error distributions per world, failing / not failing
  failure_prediction.png failure precision-recall curves and reliability diagrams per world
  paths_<world>.png     predicted and true paths over the height scan for a few windows
"""

from __future__ import annotations

import dataclasses
import pathlib
import re
from collections.abc import Callable, Mapping
from typing import NamedTuple, Protocol

import numpy as np
from tqdm import tqdm

from fdm_jax.eval import metrics as metrics_lib
from fdm_jax import paper
from fdm_jax.eval import plots
from fdm_jax.io import OutDir, Paths, png_bytes, write_bytes_atomic, write_json_atomic
from fdm_jax.models.integrate import PREDICTION_DT_S

METHODS_ENV = ("const_vel", "kim", "fdm", "pretrained")  # rows of the paper's table methods_env (and ours pretrained)
MODEL_ABLATIONS = ("fdm", "no_state", "no_proprio", "no_height_scan")  # rows of model_ablations
KNOWN_METHODS = tuple(plots.METHOD_LABELS)
NO_FAILURE_PREDICTION = ("const_vel",)  # predicts no failures: its scores are shown as "-", as in the paper


class Model(Protocol):
    def predict(self, windows: dict) -> tuple[np.ndarray, np.ndarray]:
        """windows: dict of [N, ...] arrays -> (future_pose [N, T, 4], failure_prob [N, T])."""


class Windows(Protocol):
    """A test set: `fdm_jax.data.open_dataset(DIR)` or anything indexed the same way."""

    def __len__(self) -> int: ...

    def __getitem__(self, idx: np.ndarray) -> dict: ...


@dataclasses.dataclass(frozen=True)
class EvalConfig:
    """batch_size: windows per prediction call. examples_per_world: windows drawn in paths_<world>.png
    (half of them truly failing where the world has such). seed: of the example choice."""

    batch_size: int = 1024
    examples_per_world: int = 4
    seed: int = 0
    dt_s: float = PREDICTION_DT_S

    def __post_init__(self):
        if self.batch_size < 1:
            raise ValueError(f"EvalConfig.batch_size = {self.batch_size}: must be at least 1")
        if self.examples_per_world < 0:
            raise ValueError(f"EvalConfig.examples_per_world = {self.examples_per_world}: must be >= 0")


class WorldResults(NamedTuple):
    """Per-window outcomes of every method on one world.

    errors: method -> [N, T] position error, m. failure_prob: method -> [N, T]. future_failure: [N, T] bool.
    kinds: window kind -> [N] bool (`metrics.window_kinds`). env_id: [N] each window's env, the bootstrap's
    clusters (None where the test set records none).
    """

    errors: dict[str, np.ndarray]
    failure_prob: dict[str, np.ndarray]
    future_failure: np.ndarray
    kinds: dict[str, np.ndarray]  # `metrics.window_kinds` masks [N]
    env_id: np.ndarray | None


def check_method_names(names) -> None:
    unknown = [name for name in names if name not in KNOWN_METHODS]
    if unknown:
        raise ValueError(f"unknown method names {unknown}: name each model one of {list(KNOWN_METHODS)}")


def batch_indices(n_windows: int, batch_size: int) -> list[tuple[np.ndarray, int]]:
    """Index batches covering [0, n_windows), all of one size (min(batch_size, n_windows)) so jitted
    models compile once: (indices [B], number of real windows); the last batch repeats its final index."""
    size = min(batch_size, n_windows)
    batches = []
    for start in range(0, n_windows, size):
        valid = min(size, n_windows - start)
        idx = np.minimum(np.arange(start, start + size), n_windows - 1)
        batches.append((idx, valid))
    return batches


def _checked_prediction(method: str, prediction, n: int, horizon: int) -> tuple[np.ndarray, np.ndarray]:
    pose, prob = (np.asarray(p) for p in prediction)
    if pose.shape[:2] != (n, horizon) or prob.shape != (n, horizon):
        raise ValueError(
            f"model {method!r} returned future_pose {pose.shape} and failure_prob {prob.shape}; "
            f"expected [{n}, {horizon}, 4] and [{n}, {horizon}]"
        )
    if not (np.all(np.isfinite(pose)) and np.all(np.isfinite(prob))):
        raise ValueError(f"model {method!r} predicted NaN or inf: check its checkpoint and inputs")
    return pose, prob


def predict_world(models: Mapping[str, Model], windows: Windows, batch_size: int, desc: str = "") -> WorldResults:
    """Runs every model over all windows of one test set, batch by batch (each batch read once)."""
    n = len(windows)
    if n == 0:
        raise ValueError(f"test set {desc!r} holds no windows: collect it again with more envs or seconds")
    errors = {m: [] for m in models}
    probs = {m: [] for m in models}
    labels, kinds, env_ids = [], [], []
    for idx, valid in tqdm(batch_indices(n, batch_size), desc=f"eval {desc}", unit="batch", leave=False,
                           disable=None):
        batch = windows[idx]
        true_pose = np.asarray(batch["future_pose"])[:valid]
        labels.append(np.asarray(batch["future_failure"], bool)[:valid])
        env_ids.append(np.asarray(batch["env_id"])[:valid] if "env_id" in batch else None)
        kinds.append(metrics_lib.window_kinds(np.asarray(batch["commands"])[:valid],
                                              np.asarray(batch["history_proprio"])[:valid, -1, :3]))
        for method, model in models.items():
            pose, prob = _checked_prediction(method, model.predict(batch), len(idx), true_pose.shape[1])
            errors[method].append(metrics_lib.position_errors(pose[:valid], true_pose))
            probs[method].append(prob[:valid])
    return WorldResults(
        {m: np.concatenate(e) for m, e in errors.items()},
        {m: np.concatenate(p) for m, p in probs.items()},
        np.concatenate(labels),
        {name: np.concatenate([k[name] for k in kinds]) for name in kinds[0]},
        None if env_ids[0] is None else np.concatenate(env_ids),
    )


def world_metrics(results: WorldResults, thresholds: Mapping[str, float] | None = None) -> dict:
    """method -> `metrics.method_metrics` of one world (with `fitted` scores where `thresholds` holds the
    method's validation-fitted threshold)."""
    thresholds = thresholds or {}
    metrics = {
        method: metrics_lib.method_metrics(results.errors[method], results.failure_prob[method],
                                           results.future_failure, results.kinds, thresholds.get(method),
                                           results.env_id)
        for method in results.errors
    }
    for method in set(metrics) & set(NO_FAILURE_PREDICTION):
        # Its probabilities are a constant 0: a precision-recall curve or a calibration of them says nothing.
        metrics[method].update(average_precision=None, calibration_error=None)
    return metrics


# Ours (trained here, and the committed pretrained model) against every other method, and Kim et al.
# against constant velocity: the differences a comparison claims, each with a paired interval.
OURS = ("fdm", "pretrained")


def compared_pairs(methods) -> list[tuple[str, str]]:
    """(A, B) method pairs given a paired difference (`metrics.paired_difference`), in `methods`' order."""
    methods = list(methods)
    pairs = [(a, b) for a in OURS if a in methods for b in methods if b != a and not (a == "pretrained" and b == "fdm")]
    return pairs + ([("kim", "const_vel")] if {"kim", "const_vel"} <= set(methods) else [])


def paired_metrics(results: WorldResults, pairs: list[tuple[str, str]] | None = None) -> dict:
    """"A_vs_B" -> `metrics.paired_difference` over all windows, with "not_failing": the same over the
    windows that do not truly fail; for `pairs` (default `compared_pairs`)."""
    def prob(method):
        return None if method in NO_FAILURE_PREDICTION else results.failure_prob[method]

    not_failing = ~metrics_lib.truly_failing(results.future_failure)
    paired = {}
    for a, b in compared_pairs(results.errors) if pairs is None else pairs:
        args = (results.errors[a], results.errors[b], prob(a), prob(b), results.future_failure, results.env_id)
        paired[f"{a}_vs_{b}"] = {**metrics_lib.paired_difference(*args),
                                 "not_failing": metrics_lib.paired_difference(*args, mask=not_failing)}
    return paired


def example_indices(failing: np.ndarray, k: int, rng: np.random.Generator) -> np.ndarray:
    """k window indices (fewer if the set is smaller), about half of them truly failing where possible.

    failing: [N] bool. Returns sorted indices [<= k].
    """
    failing_pool, passing_pool = np.flatnonzero(failing), np.flatnonzero(~failing)
    k = min(k, failing.size)
    n_passing = min(len(passing_pool), k - min(len(failing_pool), (k + 1) // 2))
    chosen = [rng.choice(failing_pool, k - n_passing, replace=False), rng.choice(passing_pool, n_passing, replace=False)]
    return np.sort(np.concatenate(chosen)).astype(np.int64)


def _fmt_interval(interval) -> str:
    return "" if not interval else f" [{interval[0]:.2f}, {interval[1]:.2f}]"


def _fmt_offset(m: dict) -> str:
    return f"{m['final_error_mean']:.2f} ± {m['final_error_std']:.2f}{_fmt_interval(m.get('final_error_mean_ci95'))}"


def _fmt_score(value: float | None, percent: bool) -> str:
    if value is None:
        return "-"
    return f"{100 * value:.2f}" if percent else f"{value:.2f}"


def _best(values: list[float | None], lower_is_better: bool) -> float | None:
    """The best of the defined values, or None where fewer than two are defined (nothing to compare)."""
    present = [v for v in values if v is not None]
    if len(present) < 2:
        return None
    return min(present) if lower_is_better else max(present)


SCORE_COLUMNS = (("precision", True), ("recall", True), ("accuracy", True), ("f1", False))


def _table_rows(world: str, per_method: dict, methods: tuple[str, ...], table: str) -> list[str]:
    """Markdown rows of one world: the world named in the first row only; the best value per column bold."""
    present = [m for m in methods if m in per_method]
    scores = {
        m: {name: (None if m in NO_FAILURE_PREDICTION else per_method[m][name]) for name, _ in SCORE_COLUMNS}
        for m in present
    }
    best_offset = _best([per_method[m]["final_error_mean"] for m in present], lower_is_better=True)
    best_score = {name: _best([scores[m][name] for m in present], lower_is_better=False) for name, _ in SCORE_COLUMNS}
    # A best score of 0 (precision and F1 on the plane, where nothing fails) is nobody's achievement.
    best_score = {name: None if value == 0.0 else value for name, value in best_score.items()}

    def bold(text: str, is_best: bool) -> str:
        return f"**{text}**" if is_best else text

    rows = []
    for i, m in enumerate(present):
        cells = [world if i == 0 else "", plots.METHOD_LABELS[m],
                 bold(_fmt_offset(per_method[m]), per_method[m]["final_error_mean"] == best_offset),
                 paper.final_error(world, m, table)]
        for name, percent in SCORE_COLUMNS:
            value = scores[m][name]
            text = _fmt_score(value, percent)
            if name == "f1" and value is not None:
                text += _fmt_interval(per_method[m].get("f1_ci95"))
            cells.append(bold(text, value is not None and value == best_score[name]))
        rows.append("| " + " | ".join(cells + [paper.f1(world, m, table)]) + " |")
    return rows


def metrics_table(worlds: dict, methods: tuple[str, ...], method_header: str, table: str = "methods_env") -> str:
    """A markdown table laid out like the paper's table `table` (methods_env or model_ablations), with that
    table's figures beside ours."""
    header = (f"| Env. | {method_header} | Pos. Offset (m) | Paper (m) | Precision (%) | Recall (%) | Accuracy (%) "
              "| F1 Score | Paper F1 |\n|---|---|---|---|---|---|---|---|---|")
    rows = [row for world, per_method in worlds.items() for row in _table_rows(world, per_method, methods, table)]
    return "\n".join([header, *rows])


def fitted_threshold_table(worlds: dict) -> str | None:
    """F1 at each method's validation-fitted threshold beside F1 at the paper's, per world (None where no
    method has a fitted threshold)."""
    rows = [(world, method, m) for world, per_method in worlds.items() for method, m in per_method.items()
            if "fitted" in m]
    if not rows:
        return None
    lines = ["| Env. | Method | Threshold | Precision (%) | Recall (%) | F1 Score | F1 at 0.5 |", "|---|---|---|---|---|---|---|"]
    for world, method, m in rows:
        fitted = m["fitted"]
        lines.append(f"| {world} | {method} | {fitted['threshold']:.2f} | {_fmt_score(fitted['precision'], True)} | "
                     f"{_fmt_score(fitted['recall'], True)} | {_fmt_score(fitted['f1'], False)}"
                     f"{_fmt_interval(fitted['f1_ci95'])} | {_fmt_score(m['f1'], False)} |")
    return "\n".join(lines)


def split_table(worlds: dict) -> str:
    """Final-step error mean ± std (windows) of truly failing and non-failing windows per world and method."""
    lines = ["| Env. | Method | Failing (m) | Not failing (m) |", "|---|---|---|---|"]

    def cell(s: dict) -> str:
        return "-" if s["windows"] == 0 else f"{s['mean']:.2f} ± {s['std']:.2f} (n = {s['windows']})"

    for world, per_method in worlds.items():
        for i, m in enumerate(mm for mm in KNOWN_METHODS if mm in per_method):
            split = per_method[m]["split"]
            lines.append(f"| {world if i == 0 else ''} | {plots.METHOD_LABELS[m]} | "
                         f"{cell(split['failing'])} | {cell(split['not_failing'])} |")
    return "\n".join(lines)


def breakdown_table(worlds: dict) -> str:
    """Final-step error mean (windows) of the non-failing windows of each kind, per world and method."""
    kinds = next((m["breakdown"] for pm in worlds.values() for m in pm.values() if "breakdown" in m), None)
    if kinds is None:
        return "No breakdown in these metrics."
    lines = ["| Env. | Method | " + " | ".join(kinds) + " |", "|---|---|" + "---|" * len(kinds)]
    for world, per_method in worlds.items():
        for i, m in enumerate(mm for mm in KNOWN_METHODS if mm in per_method and "breakdown" in per_method[mm]):
            cells = ["-" if s["windows"] == 0 else f"{s['mean']:.2f} ({s['windows']})"
                     for s in per_method[m]["breakdown"].values()]
            lines.append(f"| {world if i == 0 else ''} | {plots.METHOD_LABELS[m]} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _fmt_difference(value: float | None, interval, scale: float = 1.0, unit: str = "") -> str:
    """'+0.12 [+0.05, +0.20]' (a tie where the interval holds 0), '-' where undefined."""
    if value is None:
        return "-"
    text = f"{scale * value:+.2f}{unit}"
    if interval:
        text += f" [{scale * interval[0]:+.2f}, {scale * interval[1]:+.2f}]"
        text += "" if metrics_lib.interval_excludes_zero(interval) else " (tie)"
    return text


def paired_table(metrics: dict) -> str:
    """Every paired difference of the report: final-step error (all windows, and non-failing ones) and F1."""
    lines = ["| Env. | A vs B | Error A - B (m) | Relative (%) | Not failing: A - B (m) | F1 A - B |",
             "|---|---|---|---|---|---|"]
    for world, pairs in metrics.get("paired", {}).items():
        for i, (name, d) in enumerate(pairs.items()):
            a, b = name.split("_vs_")
            nf = d["not_failing"]
            lines.append(f"| {world if i == 0 else ''} | {plots.METHOD_LABELS[a]} vs {plots.METHOD_LABELS[b]} | "
                         f"{_fmt_difference(d['error_difference_m'], d['error_difference_ci95'])} | "
                         f"{_fmt_difference(d['relative_difference'], d['relative_difference_ci95'], 100)} | "
                         f"{_fmt_difference(nf['error_difference_m'], nf['error_difference_ci95'])} | "
                         f"{_fmt_difference(d['f1_difference'], d['f1_difference_ci95'])} |")
    return "\n".join(lines)


def render_report(metrics: dict, figures: list[str]) -> str:
    """report.md from the metrics dict (see the module docstring) and the figure file names."""
    worlds = metrics["worlds"]
    has_ablation = any(m in per_method for per_method in worlds.values() for m in MODEL_ABLATIONS[1:])
    windows = ", ".join(f"{w}: {next(iter(pm.values()))['windows']}" for w, pm in worlds.items())
    scale = metrics.get("scale")
    scale_line = ([f"Scale: {scale['name']}; {scale['training_windows']:,} training windows "
                   f"(the paper: about 1.2 M); code at commit(s) {scale.get('commit', '?')}.", ""] if scale else [])
    parts = [
        "# Prediction evaluation",
        "",
        *scale_line,
        f"Test windows per world: {windows}. Pos. Offset: final-step (5 s) position error, mean ± std "
        "[95 % bootstrap interval of the mean]; F1 with its 95 % bootstrap interval (both resample whole envs, "
        "whose windows overlap in time, where the test set records them); 'Paper': the paper's "
        "figure in simulation (ANYmal). "
        "A window counts as failing if any step's predicted probability exceeds "
        f"{metrics_lib.FAILURE_THRESHOLD}; a positive is a failing window; scores pool all windows of a world. "
        "Best value per world in bold; '-' where undefined or, for constant velocity, not predicted.",
        "",
        "## Methods per environment (paper table methods_env)",
        "",
        metrics_table(worlds, METHODS_ENV, "Method"),
        "",
        "## Paired differences",
        "",
        "Each difference with its 95 % bootstrap interval over the same resampled windows (whole envs) for "
        "both methods; '(tie)' where the interval holds 0.",
        "",
        paired_table(metrics),
        "",
        "## Model ablations (paper table model_ablations)",
        "",
        metrics_table(worlds, MODEL_ABLATIONS, "Method Variation", "model_ablations") if has_ablation
        else "No ablation runs given.",
        "",
        *([] if (fitted := fitted_threshold_table(worlds)) is None else [
            "## Failure scores at the validation-fitted threshold",
            "",
            "Each run's threshold with the best F1 on its validation set (`python -m fdm_jax threshold`), "
            "never on a test set, beside F1 at the paper's 0.5.",
            "",
            fitted,
            "",
        ]),
        "## Final-step error of truly failing and non-failing windows",
        "",
        split_table(worlds),
        "",
        "## Final-step error of non-failing windows by kind",
        "",
        f"Windows after a command change (the first command differs from the one before t0 by more than "
        f"{metrics_lib.COMMAND_CHANGE}), turning (mean |yaw rate| over {metrics_lib.TURNING_RATE} rad/s) or "
        "straight, and by mean commanded speed (slow < 0.5 m/s <= medium < 1.0 m/s <= fast); mean in m "
        "(windows).",
        "",
        breakdown_table(worlds),
        "",
        "## Figures",
        "",
        *[f"![{name}]({name})" for name in figures],
        "",
    ]
    return "\n".join(parts)


def _file_safe(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]", "_", name)


def write_figures(
    results: dict[str, WorldResults],
    examples: dict[str, tuple[dict, dict]],
    out_dir: pathlib.Path,
    dt_s: float,
    histories: Mapping[str, list[dict]] | None = None,
) -> list[str]:
    """Writes the PNG figures (with the runs' training curves if `histories` has any); returns their file
    names (relative to out_dir)."""
    figures = {
        "step_error.png": plots.step_error_figure({w: r.errors for w, r in results.items()}, dt_s),
        "final_error_split.png": plots.final_error_split_figure(
            {w: {m: e[:, -1] for m, e in r.errors.items()} for w, r in results.items()},
            {w: metrics_lib.truly_failing(r.future_failure) for w, r in results.items()},
        ),
    }
    figures["failure_prediction.png"] = plots.failure_prediction_figure(
        {w: {m: metrics_lib.window_failure_score(p) for m, p in r.failure_prob.items()
             if m not in NO_FAILURE_PREDICTION} for w, r in results.items()},
        {w: metrics_lib.truly_failing(r.future_failure) for w, r in results.items()},
    )
    for world, (windows, predictions) in examples.items():
        figures[f"paths_{_file_safe(world)}.png"] = plots.example_paths_figure(
            world, windows["height_scan"], windows["future_pose"], windows["future_failure"], predictions
        )
    if histories and any(histories.values()):
        figures["training_curves.png"] = plots.training_curves_figure(dict(histories))
    for name, fig in figures.items():
        write_bytes_atomic(out_dir / name, png_bytes(fig))
    return list(figures)


def evaluate(
    models: Mapping[str, Model],
    datasets: Mapping[str, Windows],
    out_dir: str | pathlib.Path,
    config: EvalConfig = EvalConfig(),
    scale: Mapping | None = None,
    histories: Mapping[str, list[dict]] | None = None,
    thresholds: Mapping[str, float] | None = None,
) -> dict:
    """Evaluates every model on every test world and writes the report (see the module docstring).

    Args:
      models: method name (one of KNOWN_METHODS) -> model with `predict(windows)`.
      datasets: test world name -> its windows (`fdm_jax.data.open_dataset`).
      out_dir: the report directory (created).
      config: batching and example choice.
      scale: what the models were trained at ({"name", "training_windows", "commit", ...}), stored as
        metrics["scale"] and stated at the top of the report.
      histories: method -> its run's per-epoch log (`fdm_jax.models.runs.read_history`), drawn as
        training curves.
      thresholds: method -> its failure threshold fitted on a validation set (`fdm_jax.eval.threshold`):
        F1 there is reported beside the paper's 0.5.

    Returns:
      the metrics dict written to metrics.json.
    """
    if not models or not datasets:
        raise ValueError(f"nothing to evaluate: {len(models)} models, {len(datasets)} test sets; give both")
    check_method_names(models)
    out_dir = pathlib.Path(out_dir)
    rng = np.random.default_rng(config.seed)
    results, examples = {}, {}
    for world, windows in datasets.items():
        results[world] = predict_world(models, windows, config.batch_size, desc=world)
        idx = example_indices(metrics_lib.truly_failing(results[world].future_failure), config.examples_per_world, rng)
        if idx.size:
            chosen = windows[idx]
            examples[world] = (chosen, {m: model.predict(chosen) for m, model in models.items()})
    metrics = {"worlds": {world: world_metrics(r, thresholds) for world, r in results.items()},
               "paired": {world: paired_metrics(r) for world, r in results.items()},
               **({"scale": dict(scale)} if scale else {})}
    figures = write_figures(results, examples, out_dir, config.dt_s, histories)
    write_bytes_atomic(out_dir / "report.md", render_report(metrics, figures).encode())
    write_json_atomic(out_dir / "metrics.json", metrics)
    return metrics


@dataclasses.dataclass(frozen=True)
class EvalArgs:
    """Evaluate trained runs (and constant velocity) on test collections; write metrics.json, report.md, plots."""

    run: Paths
    """Run directories (`python -m fdm_jax train --out`; repeat --run), one per method: fdm, kim, ablations."""
    test: Paths
    """Test collections (`python -m fdm_jax collect --out`; repeat --test), one per world."""
    out: OutDir
    """Report directory; refused if it holds a report, unless --overwrite."""
    const_vel: bool = True
    """Also evaluate the constant-velocity baseline."""
    batch_size: int = EvalConfig.batch_size
    """Windows per prediction call."""
    examples_per_world: int = EvalConfig.examples_per_world
    """Windows drawn in paths_WORLD.png (half of them truly failing where the world has such)."""
    seed: int = EvalConfig.seed
    """Seeds the choice of the example windows."""
    overwrite: bool = False
    """Replace the report in --out."""


REPORT_FILES = ("metrics.json", "report.md")


def refuse_existing_report(args: EvalArgs) -> None:
    """The command line's guard: raises FileExistsError where --out holds a report and --overwrite is not
    given (`eval_main` itself replaces one, as a rerun of an interrupted pipeline stage needs)."""
    if not args.overwrite and any((args.out / name).exists() for name in REPORT_FILES):
        raise FileExistsError(f"{args.out} already holds a report; pass --overwrite to replace it, or use a new "
                              "--out")


def summary_lines(metrics: dict) -> list[str]:
    """One line per world and method: final error and F1, for the end-of-command screen."""
    lines = []
    for world, per_method in metrics["worlds"].items():
        for method, m in per_method.items():
            f1 = "-" if method in NO_FAILURE_PREDICTION else _fmt_score(m["f1"], percent=False)
            lines.append(f"{world:>12} {method:>15}: final error {_fmt_offset(m)} m, F1 {f1}")
    return lines


def method_of(model) -> str:
    """The method name of a model from `load_model`: its family ('fdm', 'kim'), or the FDM's ablation."""
    ablation = getattr(model.config, "ablation", "none")
    return model.family.name if ablation == "none" else ablation


def load_run(run_dir: pathlib.Path) -> tuple[str, Model]:
    """(method name, model) of a training run's best checkpoint."""
    from fdm_jax.models.runs import load_model

    model = load_model(run_dir)
    return method_of(model), model


def eval_main(args: EvalArgs, load_run: Callable[[pathlib.Path], tuple[str, Model]] = load_run,
              scale: Mapping | None = None) -> dict:
    """The `eval` command. load_run: run directory -> (method name, model); scale: see `evaluate`."""
    from fdm_jax.data import open_dataset
    from fdm_jax.models.const_vel import ConstantVelocityModel
    from fdm_jax.models.runs import read_failure_threshold, read_history

    models, histories, thresholds = {}, {}, {}
    for run in args.run:
        method, model = load_run(run)
        if method in models:
            raise ValueError(f"two runs are both method {method!r} (the second is {run}): give one run per method")
        models[method] = model
        histories[method] = read_history(run)
        if (threshold := read_failure_threshold(run)) is not None:
            thresholds[method] = threshold
    if args.const_vel:
        models.setdefault("const_vel", ConstantVelocityModel())
    datasets = {}
    for path in args.test:
        windows = open_dataset(path)
        world = windows.world().name
        if world in datasets:
            raise ValueError(f"two test sets are both world {world!r} (the second is {path}): give one per world")
        datasets[world] = windows
        for method, model in models.items():
            trained_for = getattr(model, "platform", None)
            if trained_for is not None and trained_for != windows.platform:
                raise ValueError(f"--run of {method} was trained on platform {trained_for!r} but --test {path} holds "
                                 f"{windows.platform!r} windows; evaluate each platform's runs on its own test sets")
    config = EvalConfig(batch_size=args.batch_size, examples_per_world=args.examples_per_world, seed=args.seed)
    metrics = evaluate(models, datasets, args.out, config, scale, histories, thresholds)
    print("\n".join(summary_lines(metrics) + [f"report: {args.out / 'report.md'}"]))
    return metrics
