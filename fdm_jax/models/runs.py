"""Trained runs as inference reads them: the run directory's format and `load_model`.

```
RUN_DIR/run.json            family, platform, per-window input shapes, model / loss / train configs (the
                            latest training call's), data, init (the fine-tuned run), schedule_steps
RUN_DIR/metrics.jsonl       one line per epoch
RUN_DIR/metrics.json        the summary, once training has finished
RUN_DIR/checkpoints/last/E  after every epoch E      (orbax; items: model, train, progress)
RUN_DIR/checkpoints/best/E  at the best validation loss so far
```
"model" holds the variables and the input normalisation (all a predictor needs), "train" the optimiser
and schedule state (what `--resume` also needs), "progress" the epoch counters as JSON. Training
(`fdm_jax.train.checkpoint`) writes this format; nothing here imports training code.

An ensemble (`python -m fdm_jax ensemble`, `write_ensemble`) is a run directory of its own, loaded by
`load_model` like any run and predicting the mean of its members (a deep ensemble, e.g. training seeds):
```
ENSEMBLE_DIR/run.json            family "ensemble", platform, members (paths relative to ENSEMBLE_DIR)
ENSEMBLE_DIR/members/I/          member I, a run directory without the optimiser state (`copy_model`)
```
"""

import contextlib
import dataclasses
import functools
import json
import pathlib
import shutil
import tempfile
import typing

import jax
import jax.numpy as jnp
import numpy as np
import orbax.checkpoint as ocp
from absl import logging as absl_logging

from fdm_jax.configs import ConfigError, config_from_dict, config_to_dict
from fdm_jax.data import storage
from fdm_jax.geometry import mean_pose
from fdm_jax.io import OutDir, Paths
from fdm_jax.models.families import ModelFamily, check_window_shapes, get_family
from fdm_jax.models.fdm import count_params

RUN_FILE = "run.json"
METRICS_FILE = "metrics.jsonl"
SUMMARY_FILE = "metrics.json"
ENSEMBLE_FAMILY = "ensemble"
CHECKPOINT_KINDS = ("best", "last")
PREDICT_CHUNK = 2048


class CheckpointError(ValueError):
    """A run directory or checkpoint that cannot be used: missing, corrupt, or made for other inputs."""


# The run.json fields that loading, resuming and describing a run read, by family.
RUN_FIELDS = ("family", "platform", "input_shapes", "model_config", "train_config")
ENSEMBLE_FIELDS = ("family", "platform", "members")


def _not_a_run(run_dir: pathlib.Path) -> str:
    """What a path given as a training run is instead, and what to pass."""
    if not run_dir.exists():
        return f"it does not exist (train one with `python -m fdm_jax train --out {run_dir}`)"
    if run_dir.is_file():
        directory = f"; pass its directory {run_dir.parent}" if (run_dir.parent / RUN_FILE).is_file() else ""
        return f"it is a file{directory}"
    if storage.is_collection(run_dir):
        return (f"it is a collection (`collect --out`): train on it with `python -m fdm_jax train --data {run_dir}` "
                "and pass that run's --out")
    return f"{RUN_FILE} is missing (train with --out {run_dir})"


def read_run_meta(run_dir: pathlib.Path) -> dict:
    """run.json of a run or ensemble directory; raises CheckpointError saying what the path is instead, or
    which fields a damaged run.json lacks."""
    run_dir = pathlib.Path(run_dir)
    path = run_dir / RUN_FILE
    if not path.is_file():
        raise CheckpointError(f"{run_dir} is not a training run: {_not_a_run(run_dir)}")
    try:
        meta = json.loads(path.read_text())
    except json.JSONDecodeError as err:
        raise CheckpointError(f"{path} is corrupt ({err}); retrain or restore the run directory") from err
    if not isinstance(meta, dict):
        raise CheckpointError(f"{path} is corrupt (not a JSON object); retrain or restore the run directory")
    fields = ENSEMBLE_FIELDS if meta.get("family") == ENSEMBLE_FAMILY else RUN_FIELDS
    if missing := [name for name in fields if name not in meta]:
        raise CheckpointError(f"{path} lacks {', '.join(missing)}: it was not written by fdm_jax or was edited; "
                              "retrain or restore the run directory")
    return meta


THRESHOLD_FILE = "failure_threshold.json"  # written by `python -m fdm_jax threshold` (fdm_jax/eval/threshold.py)


def best_checkpoint_epoch(run_dir: pathlib.Path) -> int | None:
    """The epoch of the run's best checkpoint (what `load_model` loads), None before the first one."""
    if not (pathlib.Path(run_dir) / "checkpoints" / "best").is_dir():
        return None
    with _orbax_quiet(), checkpoint_manager(run_dir, "best", read_only=True) as manager:
        return manager.latest_step()


def read_failure_threshold(run_dir: pathlib.Path) -> float | None:
    """The run's fitted threshold, or None where `threshold` has not been run on it.

    Raises ValueError if the file is corrupt or was fitted on another best checkpoint than the run's now
    (the run trained on after the fit)."""
    path = pathlib.Path(run_dir) / THRESHOLD_FILE
    if not path.exists():
        return None
    refit = f"fit it again: python -m fdm_jax threshold --run {run_dir} --val VALIDATION_DIR"
    try:
        fitted = json.loads(path.read_text())
        threshold, epoch = float(fitted["threshold"]), fitted["checkpoint_epoch"]
    except (json.JSONDecodeError, KeyError, TypeError, ValueError) as err:
        raise ValueError(f"{path} is corrupt ({err!r}); {refit}") from err
    if not 0.0 < threshold < 1.0:
        raise ValueError(f"{path} holds threshold {threshold}, not a probability in (0, 1); {refit}")
    if epoch != (best := best_checkpoint_epoch(run_dir)):
        raise ValueError(f"{path} was fitted on the checkpoint of epoch {epoch}, but the run's best checkpoint "
                         f"is now epoch {best}; {refit}")
    return threshold


def checkpoint_provenance(run_dir: pathlib.Path) -> dict:
    """What the run's best checkpoint (the one `load_model` loads) has trained on: {"epoch", "train_windows"
    (the windows of its epoch's training set), "steps" (optimiser steps up to it), "samples" (windows drawn
    over those steps, repeats counted), "batch_size" (as trained: at most the training windows)}.

    Runs logged before the log carried the step count give steps from each epoch's windows and the batch
    size in run.json (every epoch drops its last partial batch)."""
    run_dir = pathlib.Path(run_dir)
    epoch = best_checkpoint_epoch(run_dir)
    history = [line for line in read_history(run_dir) if line["epoch"] <= (epoch or 0)]
    if epoch is None or not history:
        raise ValueError(f"{run_dir} has no best checkpoint yet: train it (python -m fdm_jax train --out {run_dir})")
    windows = int(history[-1]["train_windows"])
    # The trainer caps the batch at the training set's size.
    batch_size = min(int(read_run_meta(run_dir)["train_config"]["batch_size"]), windows)
    steps = (int(history[-1]["step"]) if "step" in history[-1]
             else sum(int(line["train_windows"]) // batch_size for line in history))
    return {"epoch": epoch, "train_windows": windows, "steps": steps, "samples": steps * batch_size,
            "batch_size": batch_size}


def read_history(run_dir: pathlib.Path) -> list[dict]:
    """The run's per-epoch log lines (metrics.jsonl), oldest first; empty before the first epoch."""
    path = pathlib.Path(run_dir) / METRICS_FILE
    if not path.exists():
        return []
    try:
        return [json.loads(line) for line in path.read_text().splitlines() if line]
    except json.JSONDecodeError as err:
        raise CheckpointError(f"{path} is corrupt ({err}); retrain or restore the run directory") from err


def checkpoint_manager(run_dir: pathlib.Path, kind: str, read_only: bool = False) -> ocp.CheckpointManager:
    options = ocp.CheckpointManagerOptions(
        max_to_keep=1, enable_async_checkpointing=False, create=not read_only, read_only=read_only
    )
    return ocp.CheckpointManager(pathlib.Path(run_dir).absolute() / "checkpoints" / kind, options=options)


def _check_shapes(restored, template, what: str, path: pathlib.Path) -> None:
    restored_leaves = jax.tree_util.tree_flatten_with_path(restored)[0]
    template_shapes = {jax.tree_util.keystr(k): np.shape(v) for k, v in jax.tree_util.tree_flatten_with_path(template)[0]}
    for key, value in restored_leaves:
        name = jax.tree_util.keystr(key)
        if np.shape(value) != template_shapes.get(name):
            raise CheckpointError(
                f"checkpoint {path}: {what} {name} has shape {np.shape(value)}, the run's configuration expects "
                f"{template_shapes.get(name)}; the checkpoint belongs to another model or input size"
            )


@contextlib.contextmanager
def _orbax_quiet():
    """Orbax logs every read-only open as an absl warning; a load says what matters itself."""
    level = absl_logging.get_verbosity()
    absl_logging.set_verbosity(absl_logging.ERROR)
    try:
        yield
    finally:
        absl_logging.set_verbosity(level)


def _on_one_device(template):
    """The template's leaves as arrays of this process's first device: a checkpoint restores there whatever
    devices saved it (a run trained on several devices is read on one; `fdm_jax.parallel` places it after)."""
    device = jax.sharding.SingleDeviceSharding(jax.local_devices()[0])
    return jax.tree.map(lambda leaf: jax.ShapeDtypeStruct(np.shape(leaf), leaf.dtype, sharding=device), template)


def restore_checkpoint(run_dir: pathlib.Path, kind: str, templates: dict) -> dict:
    """Restores the items named in `templates` ({"model": tree, "train": tree, "progress": None}) from the
    newest checkpoint of `kind`; raises CheckpointError saying what is missing, corrupt or mismatched."""
    if kind not in CHECKPOINT_KINDS:
        raise ValueError(f"checkpoint kind must be one of {CHECKPOINT_KINDS}, got {kind!r}")
    directory = pathlib.Path(run_dir) / "checkpoints" / kind
    if not directory.is_dir():
        raise CheckpointError(f"{run_dir} has no {kind!r} checkpoint ({directory} is missing)")
    with _orbax_quiet(), checkpoint_manager(run_dir, kind, read_only=True) as manager:
        step = manager.latest_step()
        if step is None:
            raise CheckpointError(f"{directory} holds no finished checkpoint")
        args = {
            name: ocp.args.JsonRestore() if template is None else ocp.args.StandardRestore(_on_one_device(template))
            for name, template in templates.items()
        }
        try:
            restored = manager.restore(step, args=ocp.args.Composite(**args))
        except Exception as err:  # orbax raises many types for unreadable or mismatched files
            raise CheckpointError(
                f"checkpoint {directory / str(step)} cannot be read: it is corrupt, incomplete or of another "
                f"model ({type(err).__name__}: {str(err)[:300]})"
            ) from err
    result = {name: restored[name] for name in templates}
    for name, template in templates.items():
        if template is not None:
            _check_shapes(result[name], template, name, directory / str(step))
    return result


def example_windows(input_shapes: dict) -> dict:
    """One all-zero window per field, [1, *shape], for initialising a module of these input sizes."""
    return {name: np.zeros((1,) + tuple(shape), np.float32) for name, shape in input_shapes.items()}


def abstract_variables(family: ModelFamily, module, input_shapes: dict):
    """Shapes and dtypes of the module's variables, without computing them."""
    windows = example_windows(input_shapes)
    return jax.eval_shape(lambda: family.init(module, jax.random.key(0), windows))


@dataclasses.dataclass(frozen=True)
class TrainedModel:
    """A trained model behind the common interface: `predict(windows)`, `num_params`.

    For planners: `module` (flax module with `encode_observation` / `forecast`), `variables`, and
    `normalize(windows)` for the inputs they feed it.

    members: 0 for one model; K for an ensemble of K models of this family, configuration and input layout,
    whose `variables` and `normalizer` are the members' stacked on a leading axis [K, ...] and whose
    prediction is the members' mean (`ensemble_mean`).
    """

    family: ModelFamily
    config: typing.Any
    module: typing.Any
    variables: dict
    normalizer: typing.Any
    platform: str
    input_shapes: dict
    run_dir: str
    members: int = 0

    @property
    def num_params(self) -> int:
        return count_params(self.variables["params"])

    def normalize(self, windows: dict) -> dict:
        return self.family.normalize(windows, self.normalizer)

    def pure_predict(self):
        """`predict` as a pure JAX function of raw windows {field: [N, ...]} -> (future_pose, failure_prob),
        the weights and normalisation its constants (for jit and `jax.export`)."""
        return functools.partial(_predict, self.family, self.module, self.members, self.variables, self.normalizer)

    def predict(self, windows: dict) -> tuple[np.ndarray, np.ndarray]:
        """windows: dict of [N, ...] arrays as `open_dataset` yields them (raw, not normalised).

        Returns:
          (future_pose [N, T, 4] (x m, y m, sin yaw, cos yaw), base frame at t0; failure_prob [N, T]).
        """
        check_window_shapes(windows, self.input_shapes, f"the {self.family.name} model of {self.run_dir}")
        inputs = {name: np.asarray(windows[name], np.float32) for name in self.input_shapes}
        for name, value in inputs.items():
            finite = np.isfinite(value.reshape(len(value), -1)).all(axis=1)
            if not finite.all():
                raise ValueError(f"windows {np.flatnonzero(~finite)[:5].tolist()} hold NaN or inf in {name!r}; "
                                 "the model cannot predict from them (drop or repair those windows)")
        n = len(inputs[self.family.input_fields[0]])
        chunk = min(PREDICT_CHUNK, 1 << max(n - 1, 0).bit_length())  # one compiled size per power of two
        poses, probs = [], []
        for start in range(0, n, chunk):
            part = {k: v[start : start + chunk] for k, v in inputs.items()}
            rows = len(part[self.family.input_fields[0]])
            padded = {k: np.concatenate([v, np.repeat(v[:1], chunk - rows, axis=0)]) for k, v in part.items()}
            pose, prob = _predict_jit(self.family, self.module, self.members, self.variables, self.normalizer,
                                      padded)
            poses.append(np.asarray(pose)[:rows])
            probs.append(np.asarray(prob)[:rows])
        return np.concatenate(poses), np.concatenate(probs)


def ensemble_mean(poses: jnp.ndarray, failure_prob: jnp.ndarray) -> tuple[jnp.ndarray, jnp.ndarray]:
    """The ensemble's prediction from its K members' (poses [K, ..., 4], failure_prob [K, ...]): the mean pose
    (`geometry.mean_pose`) and the mean failure probability."""
    return mean_pose(poses), jnp.mean(failure_prob, axis=0)


def _predict(family, module, members, variables, normalizer, windows):
    def one(variables, normalizer):
        return family.predict(family.apply_eval(module, variables, family.normalize(windows, normalizer)))

    if not members:
        return one(variables, normalizer)
    return ensemble_mean(*jax.vmap(one)(variables, normalizer))


_predict_jit = jax.jit(_predict, static_argnums=(0, 1, 2))


def load_model(run_dir, which: str = "best", platform: str | None = None) -> TrainedModel:
    """Loads a trained model from a run directory.

    Args:
      run_dir: directory written by `python -m fdm_jax train --out RUN_DIR`.
      which: "best" (lowest validation loss) or "last".
      platform: if given, refuse a model trained for another platform.

    Raises:
      CheckpointError naming what is missing, corrupt or mismatched.
    """
    run_dir = pathlib.Path(run_dir)
    meta = read_run_meta(run_dir)
    if platform is not None and meta["platform"] != platform:
        raise CheckpointError(f"{run_dir} holds a model of platform {meta['platform']!r}, not {platform!r}")
    if meta["family"] == ENSEMBLE_FAMILY:
        if which != "best":
            raise CheckpointError(f"{run_dir} is an ensemble, which keeps only its members' best checkpoints, "
                                  f"not {which!r}")
        return _load_ensemble(run_dir, [run_dir / member for member in meta["members"]])
    family = get_family(meta["family"])
    try:
        config = config_from_dict(family.config_type, meta["model_config"])
    except ConfigError as err:
        raise CheckpointError(f"{run_dir / RUN_FILE}: {err}") from err
    input_shapes = {name: tuple(shape) for name, shape in meta["input_shapes"].items()}
    module = family.build(config, input_shapes)
    template = {
        "variables": abstract_variables(family, module, input_shapes),
        "normalizer": family.normalizer_template(input_shapes),
    }
    restored = restore_checkpoint(run_dir, which, {"model": template})["model"]
    return TrainedModel(
        family=family,
        config=config,
        module=module,
        variables=jax.tree_util.tree_map(jnp.asarray, restored["variables"]),
        normalizer=jax.tree_util.tree_map(jnp.asarray, restored["normalizer"]),
        platform=meta["platform"],
        input_shapes=input_shapes,
        run_dir=str(run_dir),
    )


def model_identity(family_name: str, config, input_shapes: dict) -> dict:
    """What two runs must share to hold the same model up to its weights (an ensemble's members, a fine-tune
    and its --init): {"family", "model config", "input shapes"}, comparable with ==."""
    return {"family": family_name, "model config": config_to_dict(config),
            "input shapes": {name: tuple(shape) for name, shape in input_shapes.items()}}


def _describe(model: TrainedModel) -> dict:
    return {**model_identity(model.family.name, model.config, model.input_shapes), "platform": model.platform}


def _load_ensemble(run_dir: pathlib.Path, member_dirs: list[pathlib.Path]) -> TrainedModel:
    """The members' best models stacked into one `TrainedModel` (members=K); raises CheckpointError naming a
    member that is an ensemble itself or differs from the first in family, configuration, inputs or platform."""
    if len(member_dirs) < 2:
        raise CheckpointError(f"an ensemble needs two members or more, {run_dir} names {len(member_dirs)}")
    models = [load_model(path) for path in member_dirs]
    for path, model in zip(member_dirs, models):
        if model.members:
            raise CheckpointError(f"{path} is an ensemble itself; name its members instead")
    first = _describe(models[0])
    for path, model in zip(member_dirs[1:], models[1:]):
        for what, value in _describe(model).items():
            if value != first[what]:
                raise CheckpointError(f"ensemble member {path}: its {what} is {value!r}, that of {member_dirs[0]} "
                                      f"is {first[what]!r}; an ensemble's members differ only in their weights")
    stack = lambda *leaves: jnp.stack(leaves)
    return dataclasses.replace(
        models[0], variables=jax.tree_util.tree_map(stack, *(m.variables for m in models)),
        normalizer=jax.tree_util.tree_map(stack, *(m.normalizer for m in models)), run_dir=str(run_dir),
        members=len(models))


# What a copy of a run keeps: its records and its best checkpoint without the "train" item (the optimiser
# state, twice the model's size), which only resuming training needs.
RUN_RECORDS = (RUN_FILE, METRICS_FILE, SUMMARY_FILE, THRESHOLD_FILE)
CHECKPOINT_KEEP = ("model", "progress", "_CHECKPOINT_METADATA", "commit_success.txt")


def copy_model(run: pathlib.Path, target: pathlib.Path) -> None:
    """Copies what `load_model` and a reader of `run` need into the new directory `target`: the records in
    RUN_RECORDS that exist and the best checkpoint's items in CHECKPOINT_KEEP."""
    run, target = pathlib.Path(run), pathlib.Path(target)
    epoch = best_checkpoint_epoch(run)
    if epoch is None:
        raise CheckpointError(f"{run} has no best checkpoint yet; train it for an epoch first")
    target.mkdir(parents=True)
    for name in RUN_RECORDS:
        if (run / name).exists():  # metrics.json only once the run has finished
            shutil.copy2(run / name, target / name)
    # Only the step orbax reports: an interrupted save leaves a temporary step directory beside it.
    step = pathlib.Path("checkpoints") / "best" / str(epoch)
    for item in CHECKPOINT_KEEP:
        source, dest = run / step / item, target / step / item
        dest.parent.mkdir(parents=True, exist_ok=True)
        (shutil.copytree if source.is_dir() else shutil.copy2)(source, dest)


def write_ensemble(out: pathlib.Path, member_runs: list[pathlib.Path]) -> TrainedModel:
    """Writes the ensemble of `member_runs` (training runs, each contributing its best checkpoint) to `out`,
    a new directory (layout in the module docstring), and returns it loaded. The members are checked before
    anything is written; `out` appears complete or not at all (written under a temporary name, renamed)."""
    out = pathlib.Path(out)
    if out.exists():
        raise FileExistsError(f"{out} exists; name a new directory for the ensemble")
    member_runs = [pathlib.Path(path) for path in member_runs]
    model = _load_ensemble(out, member_runs)
    out.parent.mkdir(parents=True, exist_ok=True)
    staging = pathlib.Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=out.parent))
    try:
        names = [f"members/{i}" for i in range(len(member_runs))]
        for name, source in zip(names, member_runs):
            copy_model(source, staging / name)
        meta = {"family": ENSEMBLE_FAMILY, "platform": model.platform, "members": names,
                "member_runs": [str(path) for path in member_runs]}
        (staging / RUN_FILE).write_text(json.dumps(meta, indent=2) + "\n")
        staging.rename(out)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    return model


@dataclasses.dataclass(frozen=True)
class EnsembleArgs:
    """Combine trained runs of one model (e.g. training seeds) into an ensemble run that predicts their mean."""

    out: OutDir
    """New ensemble directory; every command that takes a run (eval, threshold, navigate, export) reads it."""
    member: Paths
    """Training runs (two or more; repeat --member), of one family, configuration, input layout and platform."""


def ensemble_main(args: EnsembleArgs) -> TrainedModel:
    model = write_ensemble(args.out, list(args.member))
    print(f"ensemble of {model.members} {model.family.name} models ({model.num_params:,} parameters in all) "
          f"-> {args.out}")
    return model
