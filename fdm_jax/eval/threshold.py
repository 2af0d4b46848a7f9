"""The failure threshold fitted on a validation set: `python -m fdm_jax threshold --run RUN --val DIR`.

The paper flags a window as failing when some step's failure probability exceeds 0.5. A model stopped
early on data where most windows fail can be calibrated otherwise: the medium-scale FDM under-predicts
failures (of the windows it scores 0.3, about half fail), so at 0.5 it misses failures and its planner
accepts candidates that collide. The threshold with the best F1 on a validation set (never a test set) is
written to RUN/failure_threshold.json; `eval` reports F1 at it beside the paper's 0.5, and `navigate
--fitted-threshold` plans with it as the risk threshold.
"""

from __future__ import annotations

import dataclasses
import pathlib

from fdm_jax.eval import metrics as metrics_lib
from fdm_jax.eval.report import predict_world
from fdm_jax.io import write_json_atomic
from fdm_jax.models.runs import THRESHOLD_FILE, best_checkpoint_epoch


class NoFailingWindowsError(ValueError):
    """The validation set holds no failing window, so no threshold can be fitted on it."""


def fit_failure_threshold(model, windows, batch_size: int = 2048, name: str = "validation") -> dict:
    """The F1-optimal window threshold of `model` (`predict(windows)`) on a validation set of windows:
    {threshold, f1, f1_at_paper_threshold, windows, failing}. name: what errors call the set (its path)."""
    results = predict_world({"model": model}, windows, batch_size, desc=name)
    probability = results.failure_prob["model"]
    score = metrics_lib.window_failure_score(probability)
    failing = metrics_lib.truly_failing(results.future_failure)
    fitted = metrics_lib.f1_optimal_threshold(score, failing)
    if fitted is None and failing.any():
        raise ValueError(f"the model scores every one of the validation set's {len(score)} windows 0: no "
                         "threshold flags any; check that the run is trained (its best checkpoint)")
    if fitted is None:
        raise NoFailingWindowsError(f"the validation set's {len(score)} windows hold no failure: no threshold "
                                    "can be fitted on it; collect the validation set on a world with obstacles")
    paper = metrics_lib.failure_scores(metrics_lib.predicted_failing(probability), failing)["f1"]
    return {"threshold": fitted[0], "f1": fitted[1], "f1_at_paper_threshold": paper,
            "windows": int(len(score)), "failing": int(failing.sum())}


@dataclasses.dataclass(frozen=True)
class ThresholdArgs:
    """Fit a run's failure threshold (best F1) on a validation collection; writes RUN/failure_threshold.json."""

    run: pathlib.Path
    """Training run directory (its best checkpoint is used)."""
    val: pathlib.Path
    """Validation collection (`collect --out`): not a test set. A rounds run's is RUN/rounds/validation."""
    batch_size: int = 2048
    """Windows per prediction call."""


def threshold_main(args: ThresholdArgs) -> dict:
    from fdm_jax.data import open_dataset
    from fdm_jax.models.runs import load_model

    model = load_model(args.run)
    windows = open_dataset(args.val)
    if windows.platform != model.platform:
        raise ValueError(f"--val {args.val} holds {windows.platform!r} windows but --run {args.run} was trained "
                         f"on {model.platform!r}")
    fitted = {**fit_failure_threshold(model, windows, args.batch_size, str(args.val)), "val": str(args.val),
              "checkpoint_epoch": best_checkpoint_epoch(args.run)}
    write_json_atomic(pathlib.Path(args.run) / THRESHOLD_FILE, fitted)
    print(f"failure threshold {fitted['threshold']:.3f} (validation F1 {fitted['f1']:.3f}, at 0.5: "
          f"{fitted['f1_at_paper_threshold']:.3f}; {fitted['windows']} windows) -> {args.run / THRESHOLD_FILE}")
    return fitted
