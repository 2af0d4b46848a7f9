"""Training loop: a jitted train step (augment, normalise, forward, loss, grads, optax update), validation
after every epoch, reduce-on-plateau on the validation loss (or a cosine decay), best and last checkpoints,
`--resume`.

Host side: batches are read from the dataset while the previous step runs; every epoch appends one JSON line
to RUN_DIR/metrics.jsonl. Every training and validation batch is checked on the host before it is used
(before augmentation, which would hide a NaN height scan behind the no-hit value): windows holding NaN or
inf stop training with `NonFiniteInputError` naming the field and the windows. A batch that still makes the
loss or gradients non-finite leaves the weights untouched and stops training with `NonFiniteLossError`.
"""

import dataclasses
import functools
import json
import pathlib
import time
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np
import optax
import tqdm
from flax import struct

from fdm_jax import parallel
from fdm_jax.configs import config_to_dict
from fdm_jax.geometry import integrate_velocities
from fdm_jax.io import write_bytes_atomic
from fdm_jax.models import runs
from fdm_jax.models.families import check_window_shapes, window_shapes
from fdm_jax.models.fdm import count_params
from fdm_jax.models.integrate import PREDICTION_DT_S
from fdm_jax.stats import scores_from_counts
from fdm_jax.train import checkpoint as ckpt
from fdm_jax.train.augment import AugmentConfig
from fdm_jax.train.families import TrainingFamily, get_training_family
from fdm_jax.train.loader import epoch_batches, padded_batches
from fdm_jax.train.optim import OptimConfig, current_learning_rate, make_optimizer, make_plateau, step_plateau

LABEL_FIELDS = ("future_pose", "future_failure")


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """Schedule of one training run (docs/reference.md, Loss and training: batch 2048, 8 epochs per round)."""

    epochs: int = 8
    batch_size: int = 2048
    eval_batch_size: int = 2048
    seed: int = 0
    optim: OptimConfig = OptimConfig()
    augment: AugmentConfig | None = AugmentConfig()  # None: no augmentation
    progress: bool = True


class NonFiniteLossError(RuntimeError):
    """A batch gave a NaN or inf loss or gradient; the weights were left as they were before it."""


class NonFiniteInputError(ValueError):
    """Windows holding NaN or inf reached training or validation; refused before any step used them."""


@struct.dataclass
class TrainState:
    variables: dict
    opt_state: Any
    plateau_state: Any
    step: jnp.ndarray


def _device_fields(windows: dict, family: TrainingFamily, indices: np.ndarray, what: str) -> dict:
    """The fields a step reads (inputs and labels), as numpy arrays; other fields stay on the host.

    Raises NonFiniteInputError if a float field holds NaN or inf, naming it and the windows (`indices`, the
    batch's dataset indices) of the `what` set."""
    fields = {name: np.asarray(windows[name]) for name in family.model.input_fields + LABEL_FIELDS}
    for name, value in fields.items():
        if np.issubdtype(value.dtype, np.floating):
            finite = np.isfinite(value.reshape(len(value), -1)).all(axis=1)
            if not finite.all():
                bad = np.asarray(indices)[~finite[:len(indices)]]  # a padded batch's copies are not named
                raise NonFiniteInputError(
                    f"{what} windows {bad[:5].tolist()}{' ...' if len(bad) > 5 else ''} ({len(bad)} in this batch) "
                    f"hold NaN or inf in {name!r}; re-collect the data or drop those windows")
    return fields


def make_train_step(family: TrainingFamily, module, loss_config, optimizer, augment: AugmentConfig | None):
    """Returns jitted step(state, normalizer, windows, key) -> (state, metrics).

    windows: raw fields of `_device_fields`, [B, ...]. The key is folded with the step count, so a resumed
    run draws the same augmentation and dropout as an uninterrupted one.
    """

    def step(state: TrainState, normalizer, windows: dict, key: jax.Array):
        augment_key, dropout_key = jax.random.split(jax.random.fold_in(key, state.step))
        raw = family.augment(augment_key, windows, augment) if augment is not None and family.augment else windows
        inputs = family.model.normalize(raw, normalizer)
        params = state.variables["params"]

        def loss_fn(params):
            outputs, collections = family.apply_train(module, {**state.variables, "params": params}, inputs, dropout_key)
            loss, terms = family.loss(outputs, windows["future_pose"], windows["future_failure"], loss_config)
            return loss, (terms, collections)

        (loss, (terms, collections)), grads = jax.value_and_grad(loss_fn, has_aux=True)(params)
        grad_norm = optax.tree.norm(grads)
        updates, opt_state = optimizer.update(grads, state.opt_state, params)
        # The plateau schedule's scale on Adam's updates is a scale on its learning rate.
        updates = jax.tree_util.tree_map(lambda u: state.plateau_state.scale * u, updates)
        updated = state.replace(
            variables={**state.variables, **collections, "params": optax.apply_updates(params, updates)},
            opt_state=opt_state,
            step=state.step + 1,
        )
        finite = jnp.isfinite(loss) & jnp.isfinite(grad_norm)
        state = jax.tree_util.tree_map(lambda new, old: jnp.where(finite, new, old), updated, state)
        return state, {"loss": loss, **terms, "grad_norm": grad_norm, "finite": finite}

    return jax.jit(step, donate_argnums=0)


def make_eval_step(family: TrainingFamily, module, loss_config):
    """Returns jitted step(variables, normalizer, windows, weight [B]) -> (per-batch weighted sums of the
    validation metrics, with the window-level failure counts tp/fp/tn/fn of "any step > 0.5", and the weight
    total); padded rows have weight 0. Only scalars come out, so a batch split over devices or processes
    needs no gather."""

    def step(variables, normalizer, windows: dict, weight: jnp.ndarray):
        outputs = family.model.apply_eval(module, variables, family.model.normalize(windows, normalizer))
        loss, terms = family.loss(outputs, windows["future_pose"], windows["future_failure"], loss_config, weight)
        pose, prob = family.model.predict(outputs)
        final_error = jnp.linalg.norm(pose[:, -1, :2] - windows["future_pose"][:, -1, :2], axis=-1)
        const_vel = integrate_velocities(windows["commands"], PREDICTION_DT_S)
        const_vel_error = jnp.linalg.norm(const_vel[:, -1, :2] - windows["future_pose"][:, -1, :2], axis=-1)
        n = jnp.sum(weight)
        sums = {"loss": loss * n, **{k: v * n for k, v in terms.items()}}
        sums["final_error_m"] = jnp.sum(final_error * weight)
        sums["const_vel_final_error_m"] = jnp.sum(const_vel_error * weight)
        predicted, actual = jnp.any(prob > 0.5, axis=1), jnp.any(windows["future_failure"], axis=1)
        for name, cell in (("tp", predicted & actual), ("fp", predicted & ~actual), ("tn", ~predicted & ~actual),
                           ("fn", ~predicted & actual)):
            sums[name] = jnp.sum(jnp.where(cell, weight, 0.0))
        return sums, n

    return jax.jit(step)


def evaluate(eval_step, variables, normalizer, dataset, indices: np.ndarray, batch_size: int, family,
             mesh: jax.sharding.Mesh | None = None) -> dict:
    """Validation metrics over dataset[indices]: weighted means of the loss terms, mean final-step position
    error of the model and of constant velocity (m), and window-level failure F1 ("any step > 0.5").

    mesh: batches split over its devices (`batch_size` a multiple of their count); None: one device."""
    mesh = mesh or parallel.device_mesh(1)
    rows = parallel.local_rows(batch_size, mesh)
    totals, count = {}, 0.0
    for start, (windows, weight) in zip(range(0, len(indices), batch_size),
                                        padded_batches(dataset, indices, batch_size)):
        fields = _device_fields({k: v[rows] for k, v in windows.items()}, family,
                                indices[start:start + batch_size][rows], "validation")
        sums, n = eval_step(variables, normalizer, *parallel.global_batch((fields, weight[rows]), mesh, batch_size))
        for key, value in sums.items():
            totals[key] = totals.get(key, 0.0) + float(value)
        count += float(n)
    counts = {name: int(round(totals.pop(name))) for name in ("tp", "fp", "tn", "fn")}
    metrics = {key: value / count for key, value in totals.items()}
    scores = scores_from_counts(**counts)
    metrics.update({k: scores[k] for k in ("f1", "precision", "recall", "accuracy")})
    return metrics


def _run_meta(family: TrainingFamily, model_config, loss_config, cfg: TrainConfig, platform: str, shapes: dict) -> dict:
    return {
        "family": family.name,
        "platform": platform,
        "input_shapes": {name: list(shape) for name, shape in shapes.items()},
        "model_config": config_to_dict(model_config),
        "loss_config": config_to_dict(loss_config),
        "train_config": config_to_dict(cfg),
    }


def _resumed_settings(train_config: dict) -> dict:
    """The training settings a resumed run must keep, flattened ("optim.learning_rate": ...): all but the
    epochs (rounds extend a run; a cosine schedule's steps are checked on their own) and the progress bar.
    Runs written before the schedule option trained on the plateau."""
    flat = {}

    def walk(prefix, value):
        if isinstance(value, dict):
            for key, item in value.items():
                walk(f"{prefix}{key}.", item)
        else:
            flat[prefix[:-1]] = value

    walk("", {key: value for key, value in train_config.items() if key not in ("epochs", "progress")})
    return {"optim.schedule": "plateau", **flat}


def check_unchanged(meta: dict, expected: dict, run_dir: pathlib.Path, keys) -> None:
    """Refuses to resume the run in `run_dir` where its run.json (`meta`) differs from `expected`, this run's
    as run.json would hold it (lists, not tuples), in one of `keys`."""
    for key in keys:
        if key == "data" and (meta.get(key) is None or expected[key] is None):
            continue  # a run written before data were recorded, or a caller that names none
        if meta.get(key) != expected[key]:
            raise runs.CheckpointError(
                f"cannot resume {run_dir}: its {key} is {meta.get(key)!r}, this run's is {expected[key]!r}; "
                "use a new --out or the original settings"
            )


def _check_resumable(meta: dict, expected: dict, run_dir: pathlib.Path) -> None:
    expected = json.loads(json.dumps(expected))  # compare as stored: tuples become lists
    check_unchanged(meta, expected, run_dir,
                    ("family", "platform", "input_shapes", "model_config", "loss_config", "data", "schedule_steps"))
    theirs, ours = _resumed_settings(meta["train_config"]), _resumed_settings(expected["train_config"])
    changed = [f"{key} ({theirs.get(key)!r} there, {ours.get(key)!r} now)"
               for key in sorted(set(theirs) | set(ours)) if theirs.get(key) != ours.get(key)]
    if changed:
        raise runs.CheckpointError(f"cannot resume {run_dir} with other training settings: {', '.join(changed)}; "
                                   "use a new --out or the original settings")


def _append_metrics(run_dir: pathlib.Path, line: dict) -> None:
    with open(run_dir / runs.METRICS_FILE, "a") as f:
        f.write(json.dumps(line, allow_nan=False) + "\n")


def _truncate_metrics(run_dir: pathlib.Path, last_epoch: int) -> None:
    """Drops log lines of epochs after the checkpoint a run resumes from (they are trained again), and a
    last line cut short by a stop while it was written."""
    path = run_dir / runs.METRICS_FILE
    if path.exists():
        lines = [line for line in path.read_text().splitlines() if line]
        if lines:
            try:
                json.loads(lines[-1])
            except json.JSONDecodeError:
                lines.pop()
        kept = [line for line in lines if json.loads(line)["epoch"] <= last_epoch]
        write_bytes_atomic(path, "".join(line + "\n" for line in kept).encode())


def format_score(value: float | None) -> str:
    """A score for a log line: 3 decimals, '-' where undefined (no failing window, say)."""
    return "-" if value is None else f"{value:.3f}"


def fit(
    family_name: str,
    model_config,
    loss_config,
    cfg: TrainConfig,
    train_data,
    train_indices: np.ndarray,
    val_data,
    val_indices: np.ndarray,
    run_dir,
    resume: bool = False,
    log_extra: dict | None = None,
    overwrite: bool = False,
    data_id: dict | None = None,
    on_epoch: Callable[[dict], None] | None = None,
    init: pathlib.Path | None = None,
    mesh: jax.sharding.Mesh | None = None,
) -> dict:
    """Trains until `cfg.epochs` epochs are done in `run_dir` (a resumed run continues from its last epoch).

    run.json is written together with the first epoch's checkpoints, so a run stopped before them left
    nothing to resume: `resume` then starts it afresh. A resumed run must keep its settings but for the
    number of epochs; its run.json then records the latest call's. `overwrite` replaces a run already in
    `run_dir`, once every input has been checked.

    Args:
      train_data, val_data: datasets (`len`, `ds[int array] -> dict`, `ds.metadata["platform"]`).
      train_indices, val_indices: windows of each to use.
      log_extra: fields added to every metrics line (e.g. the round).
      data_id: what identifies the data (e.g. the collection paths), stored in run.json; resuming with
        other data is refused.
      on_epoch: called with each epoch's metrics line once it is logged (e.g. a TensorBoard writer).
      init: fine-tuning: a run whose best weights and input normaliser this run starts from (a fresh
        optimiser and schedule), instead of a new initialisation and a normaliser fitted on train_data.
        Its family, platform, model config and input shapes must be this run's. A resumed run continues
        from its own last checkpoint.
      mesh: data parallelism (`fdm_jax.parallel`): every batch split over the mesh's devices, the weights
        replicated; the batch sizes must be multiples of the device count. None: one device. The device
        count is not part of the run: a run resumes on any count. With several processes, each runs `fit`
        with the same arguments, and the first writes the logs and run.json (orbax writes the checkpoints
        from all of them, into a directory they share).

    Returns:
      summary: run_dir, epochs, best_epoch, best_val_loss, last (the last epoch's metrics line), num_params.
    """
    family = get_training_family(family_name)
    run_dir = pathlib.Path(run_dir)
    platform = train_data.metadata["platform"]
    if val_data.metadata["platform"] != platform:
        raise ValueError(f"validation data are of platform {val_data.metadata['platform']!r}, training data of {platform!r}")
    mesh = mesh or parallel.device_mesh(1)
    batch_size = min(cfg.batch_size, len(train_indices))
    if batch_size < 1:
        raise ValueError("the training set holds no windows")
    if len(val_indices) < 1:
        raise ValueError("the validation set holds no windows")
    parallel.check_divisible(batch_size, mesh, "--batch-size")
    # Padded to the device count: padding rows weigh nothing.
    eval_batch_size = -(-min(cfg.eval_batch_size, len(val_indices)) // mesh.size) * mesh.size
    probe = train_data[train_indices[:1]]
    shapes = window_shapes(probe, family.model.input_fields)
    check_window_shapes(val_data[val_indices[:1]], shapes, "the training data")
    # The validation set is read once before anything is written: a NaN there would
    # otherwise surface after a whole epoch, leaving a run without a checkpoint.
    for start in range(0, len(val_indices), cfg.eval_batch_size):
        chunk = np.asarray(val_indices[start:start + cfg.eval_batch_size])
        _device_fields(val_data[chunk], family, chunk, "validation")
    module = family.model.build(model_config, shapes)
    total_steps = cfg.epochs * (len(train_indices) // batch_size)
    optimizer = make_optimizer(cfg.optim, total_steps)
    plateau = make_plateau(cfg.optim)
    # A cosine schedule is laid out over the run's steps: resuming it with other epochs or data is refused.
    schedule_steps = total_steps if cfg.optim.schedule == "cosine" else None
    meta = {**_run_meta(family, model_config, loss_config, cfg, platform, shapes), "data": data_id,
            "init": None if init is None else str(init), "schedule_steps": schedule_steps}
    init_key, step_key = jax.random.split(jax.random.key(cfg.seed))

    if resume and overwrite:
        raise ValueError("--resume continues the run in --out and --overwrite replaces it: give one of them")
    resume = resume and (run_dir / runs.RUN_FILE).exists()
    warm = None if init is None or resume else warm_start(init, family, model_config, platform, shapes, optimizer,
                                                           plateau)
    if resume:
        stored = runs.read_run_meta(run_dir)
        _check_resumable(stored, meta, run_dir)
        meta = {**stored, "train_config": meta["train_config"]}
        template = initial_state(family, module, runs.example_windows(shapes), optimizer, plateau, init_key, abstract=True)
        state, normalizer, progress = _restore_last(run_dir, template, family.model.normalizer_template(shapes))
        if parallel.is_main_process():
            _truncate_metrics(run_dir, progress["epoch"])
    else:
        if (run_dir / runs.RUN_FILE).exists() and not overwrite:
            raise runs.CheckpointError(f"{run_dir} already holds a run; pass --resume to continue it, --overwrite "
                                       "to replace it, or use a new --out")
        if parallel.is_main_process():
            ckpt.clear_run(run_dir)  # a replaced run, or what a run stopped in its first epoch left
            run_dir.mkdir(parents=True, exist_ok=True)
        if warm is None:
            normalizer = family.fit_normalizer(train_data, train_indices)
            state = initial_state(family, module, probe, optimizer, plateau, init_key)
        else:
            state, normalizer = warm
        progress = {"epoch": 0, "best_epoch": None, "best_val_loss": None}
    state, normalizer = parallel.replicate((state, normalizer), mesh)

    train_step = make_train_step(family, module, loss_config, optimizer, cfg.augment)
    eval_step = make_eval_step(family, module, loss_config)
    last_line, first_epoch = None, progress["epoch"] + 1
    for epoch in range(first_epoch, cfg.epochs + 1):
        start = time.perf_counter()
        shuffle = np.random.default_rng([cfg.seed, epoch])
        state, train_metrics = _train_epoch(train_step, state, normalizer, train_data, train_indices, batch_size,
                                            shuffle, step_key, family, epoch, cfg.progress, mesh)
        val = evaluate(eval_step, state.variables, normalizer, val_data, val_indices, eval_batch_size, family, mesh)
        plateau_state = step_plateau(cfg.optim, plateau, state.plateau_state, state.variables["params"],
                                     val["loss"])
        state = state.replace(plateau_state=plateau_state)
        seconds = time.perf_counter() - start
        improved = progress["best_val_loss"] is None or val["loss"] < progress["best_val_loss"]
        if improved:
            progress = {**progress, "best_epoch": epoch, "best_val_loss": val["loss"]}
        progress = {**progress, "epoch": epoch}
        last_line = {
            "epoch": epoch,
            **(log_extra or {}),
            "train_windows": len(train_indices),
            "val_windows": len(val_indices),
            "step": int(state.step),  # optimiser steps so far: what a checkpoint of this epoch has trained
            **{f"train_{k}": v for k, v in train_metrics.items()},
            **{f"val_{k}": v for k, v in val.items()},
            "learning_rate": current_learning_rate(cfg.optim, total_steps, int(state.step), state.plateau_state),
            "seconds": seconds,
            "train_samples_per_s": (len(train_indices) // batch_size) * batch_size / seconds,
        }
        # The line goes first: a stop before the "last" checkpoint resumes from the one before, which drops
        # it again, where a stop after the checkpoint would have lost it for good.
        if parallel.is_main_process():
            _append_metrics(run_dir, last_line)
        model_tree, train_tree = _checkpoint_trees(state, normalizer)
        if improved:
            ckpt.save_checkpoint(run_dir, "best", epoch, model_tree, train_tree, progress)
        ckpt.save_checkpoint(run_dir, "last", epoch, model_tree, train_tree, progress)
        # This call's settings (rounds grow the epochs), with the run's origin.
        if epoch == first_epoch and parallel.is_main_process():
            ckpt.write_run_meta(run_dir, meta)
        if on_epoch is not None:
            on_epoch(last_line)
        if cfg.progress:
            tqdm.tqdm.write(
                f"epoch {epoch}: loss {train_metrics['loss']:.4f} (val {val['loss']:.4f}), final error "
                f"{val['final_error_m']:.3f} m (const vel {val['const_vel_final_error_m']:.3f}), "
                f"F1 {format_score(val['f1'])}"
            )
    return {
        "run_dir": str(run_dir),
        "epochs": progress["epoch"],
        "best_epoch": progress["best_epoch"],
        "best_val_loss": progress["best_val_loss"],
        "last": last_line,
        "num_params": count_params(state.variables["params"]),
    }


def _checkpoint_trees(state: TrainState, normalizer) -> tuple[dict, dict]:
    """(model item: what a predictor needs, train item: what resuming also needs)."""
    model = {"variables": state.variables, "normalizer": normalizer}
    train = {"opt_state": state.opt_state, "plateau_state": state.plateau_state, "step": state.step}
    return model, train


def _restore_last(run_dir: pathlib.Path, template: TrainState, normalizer_template):
    """(state, normalizer, progress) from the run's last checkpoint, restored into the template's structure."""
    model, train = _checkpoint_trees(template, normalizer_template)
    restored = runs.restore_checkpoint(run_dir, "last", {"model": model, "train": train, "progress": None})
    as_arrays = functools.partial(jax.tree_util.tree_map, jnp.asarray)
    state = TrainState(variables=restored["model"]["variables"], **restored["train"])
    return as_arrays(state), as_arrays(restored["model"]["normalizer"]), restored["progress"]


def initial_state(family, module, windows, optimizer, plateau, key, abstract: bool = False) -> TrainState:
    def build():
        variables = family.model.init(module, key, windows)
        return TrainState(
            variables=variables,
            opt_state=optimizer.init(variables["params"]),
            plateau_state=plateau.init(variables["params"]),
            step=jnp.zeros((), jnp.int32),
        )

    return jax.eval_shape(build) if abstract else jax.jit(build)()


def warm_start(init: pathlib.Path, family, model_config, platform: str, shapes: dict, optimizer,
               plateau) -> tuple[TrainState, Any]:
    """(state, normaliser) of a run fine-tuned from the run `init`: its best variables and input
    normaliser, a fresh optimiser and plateau schedule at step 0. Raises CheckpointError where `init`
    holds another model than this run trains."""
    trained = runs.load_model(init, platform=platform)
    if trained.members:
        raise runs.CheckpointError(f"--init {init} is an ensemble of {trained.members} models; fine-tune from one "
                                   f"of its members ({init}/members/I)")
    mine = runs.model_identity(family.name, model_config, shapes)
    theirs = runs.model_identity(trained.family.name, trained.config, trained.input_shapes)
    for what in mine:
        if mine[what] != theirs[what]:
            raise runs.CheckpointError(
                f"--init {init}: its {what} is {theirs[what]!r}, this run's is {mine[what]!r}; fine-tune with "
                "the same --model and --ablation on windows of the same layout")
    params = trained.variables["params"]
    state = TrainState(variables=trained.variables, opt_state=optimizer.init(params),
                       plateau_state=plateau.init(params), step=jnp.zeros((), jnp.int32))
    return state, trained.normalizer


def _train_epoch(train_step, state, normalizer, dataset, indices, batch_size, rng, key, family, epoch, progress,
                 mesh):
    """One pass over shuffled full batches, each split over `mesh` (this process reads its own rows);
    returns (state, mean train metrics)."""
    batches = epoch_batches(indices, batch_size, rng)
    rows = parallel.local_rows(batch_size, mesh)
    sums, pending = {}, None
    bar = tqdm.tqdm(total=len(batches), desc=f"epoch {epoch}", disable=None if progress else True, leave=False)

    def finish(metrics):
        metrics = jax.device_get(metrics)
        if not metrics.pop("finite"):
            raise NonFiniteLossError(f"epoch {epoch}: a batch of finite windows gave a non-finite loss, so "
                                     "training diverged; lower --lr")
        for name, value in metrics.items():
            sums[name] = sums.get(name, 0.0) + float(value)
        bar.update(1)
        bar.set_postfix(loss=f"{float(metrics['loss']):.4f}")

    with bar:
        for idx in batches:
            # Read while the previous step computes.
            windows = parallel.global_batch(_device_fields(dataset[idx[rows]], family, idx[rows], "training"), mesh,
                                            batch_size)
            if pending is not None:
                finish(pending)
            state, metrics = train_step(state, normalizer, windows, key)
            pending = metrics
        finish(pending)
    return state, {name: value / len(batches) for name, value in sums.items()}
