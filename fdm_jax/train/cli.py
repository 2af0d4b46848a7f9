"""`python -m fdm_jax train`: train a model on collected windows (--data) or in collect-then-train rounds.

With --rounds R each round collects fresh windows on a new terrain seed (fdm_jax.data.collect) into
RUN_DIR/rounds/round_K, a growing share of them driven by the planner with the run's current model, and
trains `epochs` more epochs on all rounds so far, continuing the same run (paper: 15 rounds of 8 epochs).
Every round is validated on the same set (--val, or RUN_DIR/rounds/validation collected once). The input
normalisation is fitted on the first round's data and kept: refitting it would move the inputs under a
partly trained network, and the later rounds' proprioception comes from the same gait and command ranges.
"""

import dataclasses
import json
import pathlib
import shutil
import time
from typing import Literal

import numpy as np

from fdm_jax import parallel
from fdm_jax.io import OutDir, Paths, write_json_atomic
from fdm_jax.models.fdm import ABLATIONS
from fdm_jax.configs import config_from_dict, with_assignments
from fdm_jax.models.runs import ENSEMBLE_FAMILY, SUMMARY_FILE, read_run_meta
from fdm_jax.robots import PLATFORM_NAMES
from fdm_jax.terrain import WORLD_NAMES
from fdm_jax.train.augment import AugmentConfig
from fdm_jax.train.checkpoint import clear_run
from fdm_jax.train.families import TRAINABLE, get_training_family
from fdm_jax.data.dataset import ConcatDataset
from fdm_jax.train.loader import holdout_split
from fdm_jax.train.optim import OptimConfig
from fdm_jax.train.trainer import TrainConfig, check_unchanged, fit, format_score

# The rounds' validation world: a seed no round uses (rounds use seed, seed + 1, ...; test sets seed + 1000).
VALIDATION_SEED_OFFSET = 500


@dataclasses.dataclass(frozen=True)
class TrainPreset:
    """Sizes a preset fills in where the command line leaves them out (batch None: the family's own)."""

    epochs: int
    batch_size: int | None
    rounds: int


PRESETS = {
    "demo": TrainPreset(epochs=6, batch_size=256, rounds=2),  # minutes on a 2-core CPU
    "paper": TrainPreset(epochs=8, batch_size=None, rounds=15),  # docs/reference.md: 8 epochs per round, 15 rounds
}


@dataclasses.dataclass(frozen=True)
class TrainArgs:
    """Train a forward dynamics model; writes RUN_DIR (run.json, metrics.jsonl, checkpoints, metrics.json)."""

    out: OutDir
    """Run directory; refused if it holds a run, unless --resume or --overwrite."""
    data: Paths = ()
    """Training collection directories (repeat --data for several); excludes --rounds."""
    val: Paths = ()
    """Validation collections; without them a share (--val-fraction) of the training windows is held out."""
    model: Literal[TRAINABLE] = "fdm"
    """Model family: ours (fdm) or the Kim et al. baseline (kim); fdm_jax.train.families."""
    ablation: Literal[ABLATIONS] = "none"
    """FDM input ablation (with --init: the init run's, which a given ablation must match)."""
    preset: Literal["demo", "paper"] = "demo"
    """Sizes for the fields left out (epochs, batch size, rounds): demo (minutes on a 2-core CPU) or paper."""
    epochs: int | None = None
    """Epochs in all, at least 1 (with --rounds: per round); default from --preset."""
    batch_size: int | None = None
    """Windows per optimiser step, at least 1 (default: the demo preset's 256; with --preset paper the
    family's, 2048 for fdm and 512 for kim)."""
    lr: float | None = None
    """Learning rate, > 0 (default: the family's)."""
    weight_decay: float = OptimConfig.weight_decay
    """Weight decay of the optimiser, >= 0 (see --decoupled-weight-decay)."""
    decoupled_weight_decay: bool = False
    """AdamW-style decay (paper) instead of L2 (authors' code)."""
    schedule: Literal["plateau", "cosine"] = "plateau"
    """Learning-rate schedule: halve on validation plateaus (authors' code), or decay along a cosine to
    1e-6 over the run's epochs (with --data only: rounds extend a run epoch by epoch)."""
    augment: bool = True
    """Train-time noise, missing patches and occlusion."""
    model_set: tuple[str, ...] | None = None
    """Architecture changes FIELD=VALUE of the family's model config, VALUE as JSON (e.g. --model-set
    dropout=0.1 state_head_features=[256,128]); not with --init; by default none."""
    loss_set: tuple[str, ...] | None = None
    """Loss changes FIELD=VALUE of the family's loss config (e.g. --loss-set failure_weight=1.0); by default
    none."""
    val_fraction: float = 0.1
    """Share of the training envs held out for validation where no --val is given, in (0, 1)."""
    max_windows: int | None = None
    """Train on a random subset of whole envs holding about this many windows, at least 1 (data-scaling
    curves)."""
    mix_data: Paths = ()
    """Collections mixed into --data's training windows (fine-tuning on real data with simulated data
    beside it, as the paper does); validation stays on --data (or --val)."""
    mix_ratio: float = 1.0
    """Mixed-in windows per --data training window, > 0, drawn as whole envs (with --mix-data)."""
    rounds: int | None = None
    """Collect-then-train rounds (needs --platform, --world); 0 or unset: train on --data."""
    platform: Literal[PLATFORM_NAMES] = "quadruped"
    """Platform to collect with in rounds."""
    world: Literal[WORLD_NAMES] = "train"
    """World to collect in, in rounds (a new seed each round)."""
    envs: int | None = None
    """Envs per round, at least 1 (default: the collect preset's)."""
    seconds: float | None = None
    """Simulated seconds per env per round, at least 5.5 (as `collect --seconds`; default: the collect
    preset's)."""
    backend: Literal["auto", "mjx", "mujoco"] = "auto"
    """Physics backend of the rounds' collections; auto: mjx on an accelerator, mujoco on a CPU."""
    planner_share: float = 0.4
    """With --rounds: share of envs driven by MPPI with the current model in the last round (rising
    linearly from 0 in the first round, as in the paper)."""
    seed: int = 0
    """Seeds the initialisation, the batches, the validation hold-out and the rounds' worlds."""
    resume: bool = False
    """Continue the run in --out from its last checkpoint with the same data and settings (a run stopped
    before its first checkpoint starts afresh; an --out that does not exist is refused)."""
    overwrite: bool = False
    """Replace the run in --out (with --rounds, its collections too), once the inputs are checked."""
    init: pathlib.Path | None = None
    """Fine-tune: start from the best weights and input normaliser of this training run instead of a fresh
    initialisation, with its architecture (--model must name its family); with --data only."""
    tensorboard: OutDir | None = None
    """Also write the per-epoch scalars (losses, validation error, F1, learning rate) as TensorBoard
    events to this directory (view them with `tensorboard --logdir DIR`, from the tensorboard extra)."""
    devices: int = 1
    """Devices every batch is split over (data parallelism; --batch-size a multiple of them), 0: every device
    of every process (a multi-process run, `fdm_jax.parallel.initialize_distributed`). Not part of the run:
    it resumes on any count. On a CPU, XLA_FLAGS=--xla_force_host_platform_device_count=N makes N."""
    progress: bool = True
    """Show a progress bar per epoch."""


def _mesh(args: TrainArgs):
    if args.devices < 0:
        raise ValueError(f"--devices must be 0 (all) or more, got {args.devices}")
    return parallel.device_mesh(args.devices or None)


def _given(value, default):
    """The flag's value where given, else the default (a given 0 stays 0, to be refused by the checks)."""
    return default if value is None else value


def _model_config(family, ablation: str, init: pathlib.Path | None):
    """The architecture to train: the family's default with the ablation, or, fine-tuning, the --init run's
    (its size too, so a fine-tune never needs the architecture restated)."""
    if init is not None:
        return _init_config(family, ablation, init)
    if ablation == "none":
        return family.model.config_type()
    if "ablation" not in {f.name for f in dataclasses.fields(family.model.config_type)}:
        raise ValueError(f"--ablation {ablation} applies to the fdm model only, not to {family.name!r}")
    return family.model.config_type(ablation=ablation)


def _init_config(family, ablation: str, init: pathlib.Path):
    meta = read_run_meta(init)
    if meta["family"] == ENSEMBLE_FAMILY:  # its members' architecture; fit then refuses to fine-tune it
        meta = read_run_meta(pathlib.Path(init) / meta["members"][0])
    if meta["family"] != family.name:
        raise ValueError(f"--init {init} holds a {meta['family']!r} model; fine-tune it with --model "
                         f"{meta['family']}, not {family.name}")
    config = config_from_dict(family.model.config_type, meta["model_config"])
    theirs = getattr(config, "ablation", "none")
    if ablation not in ("none", theirs):
        raise ValueError(f"--ablation {ablation}: --init {init} was trained with ablation {theirs!r}, and a "
                         "fine-tune keeps its inputs; leave --ablation out")
    return config


def _train_config(args: TrainArgs, family, epochs: int) -> TrainConfig:
    preset = PRESETS[args.preset]
    batch_size = _given(args.batch_size, _given(preset.batch_size, family.default_batch_size))
    lr = _given(args.lr, family.default_learning_rate)
    for name, value in (("epochs", epochs), ("batch-size", batch_size), ("lr", lr)):
        if not value > 0:
            raise ValueError(f"--{name} must be positive, got {value}")
    if not 0.0 < args.val_fraction < 1.0:
        raise ValueError(f"--val-fraction must lie in (0, 1), got {args.val_fraction}")
    if not args.weight_decay >= 0.0:
        raise ValueError(f"--weight-decay must be a non-negative number, got {args.weight_decay}")
    optim = OptimConfig(learning_rate=lr, weight_decay=args.weight_decay,
                        decoupled_weight_decay=args.decoupled_weight_decay, schedule=args.schedule)
    return TrainConfig(
        epochs=epochs, batch_size=batch_size, seed=args.seed, optim=optim,
        augment=AugmentConfig() if args.augment else None, progress=args.progress,
    )


class TensorBoardWriter:
    """An `on_epoch` callback writing a metrics line's numbers as TensorBoard scalars (train_loss as
    train/loss, val_f1 as val/f1, ...) at step = epoch. tensorboardX writes from a thread, flushing every
    few seconds for a live view; `close` writes what is still queued."""

    def __init__(self, logdir: pathlib.Path):
        from tensorboardX import SummaryWriter

        self.writer = SummaryWriter(str(logdir), flush_secs=5)

    def __call__(self, line: dict) -> None:
        for key, value in line.items():
            if key != "epoch" and isinstance(value, (int, float)) and not isinstance(value, bool):
                tag = key.replace("_", "/", 1) if key.startswith(("train_", "val_")) else key
                self.writer.add_scalar(tag, value, line["epoch"])

    def close(self) -> None:
        self.writer.close()


def _resolved(paths) -> list[str]:
    """Absolute collection paths, as run.json records the data a run trains on."""
    return [str(pathlib.Path(p).resolve()) for p in paths]


def _data_id(args: TrainArgs) -> dict:
    """What identifies the data of a run, as its run.json records them: a resumed run must name the same."""
    if args.rounds:
        return {"val": _resolved(args.val)}
    return {"data": _resolved(args.data), "val": _resolved(args.val), "val_fraction": args.val_fraction,
            "max_windows": args.max_windows, "mix_data": _resolved(args.mix_data),
            "mix_ratio": args.mix_ratio if args.mix_data else None}


def _open(paths) -> ConcatDataset:
    from fdm_jax.data import open_dataset

    return ConcatDataset([open_dataset(p, verify=True) for p in paths])  # never train on a damaged chunk


def _splits(train_data, val_paths, val_fraction: float, seed: int):
    """(train indices, validation data, validation indices)."""
    if val_paths:
        val_data = _open(val_paths)
        return np.arange(len(train_data)), val_data, np.arange(len(val_data))
    train_idx, val_idx = holdout_split(len(train_data), val_fraction, seed, train_data.env_groups())
    return train_idx, train_data, val_idx


def _loss_config(args: TrainArgs, family):
    return with_assignments(family.loss_config_type(), args.loss_set, "loss-set")


def _subset(train_data, train_idx: np.ndarray, max_windows: int, seed: int) -> np.ndarray:
    """About max_windows of train_idx, whole envs at a time (all of them if there are fewer)."""
    if max_windows < 1:
        raise ValueError(f"--max-windows must be positive, got {max_windows}")
    if max_windows >= len(train_idx):
        return train_idx
    groups = train_data.env_groups()
    _, picked = holdout_split(len(train_idx), max_windows / len(train_idx), seed,
                              None if groups is None else groups[train_idx])
    return train_idx[picked]


def _mixed(args: TrainArgs, data: ConcatDataset, train_idx: np.ndarray, val_data):
    """(data followed by --mix-data, train_idx with --mix-ratio times as many mixed-in windows, the
    validation data, which is `data` itself where validation was held out of it: its indices still fit)."""
    if not args.mix_ratio > 0:
        raise ValueError(f"--mix-ratio must be positive, got {args.mix_ratio}")
    mix = _open(args.mix_data)
    combined = ConcatDataset(data.datasets + mix.datasets)  # refuses another platform's collections
    picked = _subset(mix, np.arange(len(mix)), max(1, round(args.mix_ratio * len(train_idx))), args.seed)
    return combined, np.concatenate([train_idx, len(data) + picked]), combined if val_data is data else val_data


def _train_on_data(args: TrainArgs, family, model_config, on_epoch) -> dict:
    epochs = _given(args.epochs, PRESETS[args.preset].epochs)
    cfg = _train_config(args, family, epochs)
    train_data = _open(args.data)
    train_idx, val_data, val_idx = _splits(train_data, args.val, args.val_fraction, args.seed)
    if args.max_windows is not None:
        train_idx = _subset(train_data, train_idx, args.max_windows, args.seed)
    if args.mix_data:
        train_data, train_idx, val_data = _mixed(args, train_data, train_idx, val_data)
    return fit(family.name, model_config, _loss_config(args, family), cfg, train_data, train_idx, val_data, val_idx,
               args.out, resume=args.resume, overwrite=args.overwrite,
               data_id=_data_id(args), on_epoch=on_epoch, init=args.init, mesh=_mesh(args))


def _train_in_rounds(args: TrainArgs, family, model_config, rounds: int, on_epoch) -> dict:
    from fdm_jax.data.collect import PRESETS as COLLECT_PRESETS
    from fdm_jax.data.collect import CollectArgs, collect_main
    from fdm_jax.plan.driven import collection_rollout

    def collect(out: pathlib.Path, seed: int, envs: int | None, share: float) -> None:
        collect_main(CollectArgs(
            platform=args.platform, world=args.world, out=out, envs=envs, seconds=args.seconds,
            backend=args.backend, seed=seed, preset=args.preset, resume=out.exists(), progress=args.progress,
            planner_share=share, planner_run=args.out if share > 0 else None,
        ), rollout_for=collection_rollout)

    rounds_dir = args.out / "rounds"
    per_round = _given(args.epochs, PRESETS[args.preset].epochs)
    _train_config(args, family, per_round)  # refuses a bad flag before anything is collected or deleted
    if args.overwrite:  # the collections were made with the replaced run's planner: they go too
        shutil.rmtree(rounds_dir, ignore_errors=True)
        clear_run(args.out)
    if args.val:
        val_data = _open(args.val)
    else:
        # One validation set for every round, so that the best checkpoint and the plateau schedule compare
        # like with like: random commands on a world of its own seed, a --val-fraction of a round's envs.
        envs = _given(args.envs, COLLECT_PRESETS[args.preset].envs)
        collect(rounds_dir / "validation", args.seed + VALIDATION_SEED_OFFSET,
                max(1, round(args.val_fraction * envs)), 0.0)
        val_data = _open([rounds_dir / "validation"])
    summary = None
    for round_index in range(rounds):
        share = args.planner_share * round_index / max(rounds - 1, 1)
        collect(rounds_dir / f"round_{round_index}", args.seed + round_index, args.envs, share)
        train_data = _open([rounds_dir / f"round_{k}" for k in range(round_index + 1)])
        cfg = _train_config(args, family, per_round * (round_index + 1))
        continuing = round_index > 0 or args.resume
        summary = fit(family.name, model_config, _loss_config(args, family), cfg, train_data,
                      np.arange(len(train_data)), val_data, np.arange(len(val_data)), args.out, resume=continuing,
                      log_extra={"round": round_index}, data_id=_data_id(args), on_epoch=on_epoch,
                      mesh=_mesh(args))
    return {**summary, "rounds": rounds, "training_windows": len(train_data)}


def train_main(args: TrainArgs) -> dict:
    """Runs the training described by `args`; writes RUN_DIR/metrics.json and returns the same summary."""
    family = get_training_family(args.model)
    rounds = args.rounds or 0
    if rounds < 0:
        raise ValueError(f"--rounds must be >= 0, got {rounds}")
    if bool(rounds) == bool(args.data):
        raise ValueError("give either --data DIR (train on collected windows) or --rounds R (collect and train)")
    if rounds and args.init is not None:
        raise ValueError("--init fine-tunes on collected windows: give it with --data, not --rounds")
    if rounds and args.mix_data:
        raise ValueError("--mix-data mixes collections into --data's windows: give it with --data, not --rounds")
    if rounds and args.schedule != "plateau":
        raise ValueError(f"--schedule {args.schedule} decays over a run's epochs, which rounds extend round by "
                         "round: train rounds with --schedule plateau, or give --data")
    if args.resume and args.overwrite:
        raise ValueError("--resume continues the run in --out and --overwrite replaces it: give one of them")
    if args.init is not None and args.model_set:
        raise ValueError("--model-set changes the architecture, which a fine-tune (--init) keeps: leave one out")
    model_config = with_assignments(_model_config(family, args.ablation, args.init), args.model_set, "model-set")
    if args.resume and not pathlib.Path(args.out).exists():
        raise FileNotFoundError(f"--resume: there is no run at {args.out} to continue; leave out --resume to "
                                "start it")
    finished = pathlib.Path(args.out) / SUMMARY_FILE
    if args.resume and finished.exists():
        # The run is complete: resuming changes nothing (its summary stays the one of the real training), but
        # other data or another model would go unnoticed.
        check_unchanged(read_run_meta(args.out), {"family": family.name, "data": _data_id(args)}, args.out,
                        ("family", "data"))
        summary = json.loads(finished.read_text())
        print(f"{args.out} is already trained ({summary['epochs']} epochs); nothing to resume")
        return summary
    started = time.perf_counter()
    on_epoch = None if args.tensorboard is None else TensorBoardWriter(args.tensorboard)
    try:
        if rounds:
            summary = _train_in_rounds(args, family, model_config, rounds, on_epoch)
        else:
            summary = _train_on_data(args, family, model_config, on_epoch)
    finally:
        if on_epoch is not None:
            on_epoch.close()
    summary = {**summary, "model": family.name, "ablation": getattr(model_config, "ablation", args.ablation),
               "wall_s": time.perf_counter() - started}
    write_json_atomic(pathlib.Path(args.out) / SUMMARY_FILE, summary)
    _print_summary(summary)
    return summary


def _print_summary(summary: dict) -> None:
    last = summary["last"] or {}
    print(
        f"trained {summary['model']} ({summary['num_params']:,} parameters) for {summary['epochs']} epochs in "
        f"{summary['wall_s']:.0f} s -> {summary['run_dir']}\n"
        f"  best validation loss {summary['best_val_loss']:.4f} (epoch {summary['best_epoch']})\n"
        f"  last epoch: final-step error {last.get('val_final_error_m', float('nan')):.3f} m "
        f"(constant velocity {last.get('val_const_vel_final_error_m', float('nan')):.3f} m), "
        f"failure F1 {format_score(last.get('val_f1'))}"
    )

