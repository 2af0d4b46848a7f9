"""Writing training runs in the format `fdm_jax.models.runs` reads: run.json and orbax checkpoints.

Orbax writes each step to a temporary directory and renames it, and keeps one step per kind, so a crash
leaves the previous checkpoint intact.
"""

import pathlib
import shutil

import orbax.checkpoint as ocp

from fdm_jax.io import write_json_atomic
from fdm_jax.models.runs import (CHECKPOINT_KINDS, METRICS_FILE, RUN_FILE, SUMMARY_FILE, THRESHOLD_FILE,
                                 checkpoint_manager)


def write_run_meta(run_dir: pathlib.Path, meta: dict) -> None:
    write_json_atomic(pathlib.Path(run_dir) / RUN_FILE, meta)


def clear_run(run_dir: pathlib.Path) -> None:
    """Removes a run's own files (run.json, the logs, the summary, the fitted failure threshold, its
    checkpoints) from run_dir; anything else there, such as the collections of a rounds run, stays."""
    run_dir = pathlib.Path(run_dir)
    for name in (RUN_FILE, METRICS_FILE, SUMMARY_FILE, THRESHOLD_FILE):
        (run_dir / name).unlink(missing_ok=True)
    for kind in CHECKPOINT_KINDS:
        shutil.rmtree(run_dir / "checkpoints" / kind, ignore_errors=True)


def save_checkpoint(run_dir: pathlib.Path, kind: str, epoch: int, model: dict, train: dict, progress: dict) -> None:
    """Writes checkpoint `kind` ("best" or "last") for `epoch`, replacing the previous one of that kind.

    model: {"variables", "normalizer"}; train: {"opt_state", "plateau_state", "step"}; progress: JSON dict.
    """
    with checkpoint_manager(run_dir, kind) as manager:
        manager.save(
            epoch,
            args=ocp.args.Composite(
                model=ocp.args.StandardSave(model),
                train=ocp.args.StandardSave(train),
                progress=ocp.args.JsonSave(progress),
            ),
            force=True,
        )
        manager.wait_until_finished()
