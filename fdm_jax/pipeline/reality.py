"""The reality-gap stages of a scale (`RealityConfig`): the paper's real-world fine-tuning, with "real" data
from reality families the training simulator lacks.

Per family, before the reporting sets are opened: safe-only "real" training and validation collections of
the training world; ours fine-tuned on the real windows mixed with its own training data at each fine-tuning
rate, and ours' architecture trained on the real windows alone at each of its rates, each kept at the rate
with the lowest real validation loss; the fine-tuned run's failure threshold fitted on the simulated
validation set (real data hold no failures). In the scoring stage: the real test set, on which ours
(simulation only), the fine-tuned, the real-only model and constant velocity are scored once, with paired
differences; and the simulated test sets, on which the fine-tuned model is scored against ours (what
fine-tuning forgot). REPORTING/reality.json.

OUT/data/real_F_{train,val}, OUT/runs/real_F_finetune_lr*, real_F_only_lr*, runs/reality_selection.json,
OUT/reporting/test_real_F, reporting/reality.json
"""

from __future__ import annotations

import json
import pathlib

from fdm_jax.data import open_dataset
from fdm_jax.eval.report import EvalConfig, paired_metrics, predict_world, world_metrics
from fdm_jax.io import write_json_atomic
from fdm_jax.models.const_vel import ConstantVelocityModel
from fdm_jax.models.runs import checkpoint_provenance, load_model, read_failure_threshold
from fdm_jax.pipeline.config import TEST_WORLDS, RealityConfig, ScaleConfig
from fdm_jax.pipeline.stages import Stages
from fdm_jax.pipeline.steps import SUMMARY, Layout, collect, fit_threshold, learning_rates, preset, select_runs
from fdm_jax.train.cli import TrainArgs, train_main

SELECTION = "reality_selection.json"
RESULTS = "reality.json"
# Fine-tuned against simulation-only ours, real-only against ours, fine-tuned against real-only.
REAL_PAIRS = (("finetuned", "sim_only"), ("real_only", "sim_only"), ("finetuned", "real_only"))


def _real(cfg: ScaleConfig, stages: Stages, out: pathlib.Path, family: tuple[str, ...], envs: int, seed: int,
          backend: str, progress: bool) -> pathlib.Path:
    return collect(cfg, stages, "train", out, envs, cfg.reality.seconds, seed, backend, progress, reality=family,
                   safe_only=True)


def _train_run(cfg: ScaleConfig, stages: Stages, out: pathlib.Path, args: TrainArgs) -> pathlib.Path:
    stages.run(f"train {out.name}", (out / SUMMARY).exists(), lambda: train_main(args))
    return out


def train_reality(cfg: ScaleConfig, layout: Layout, stages: Stages, training: tuple[pathlib.Path, ...],
                  validation: pathlib.Path, ours: pathlib.Path, backend: str, progress: bool) -> dict:
    """Every family's real collections and its selected runs (module docstring): {family name: {"finetuned":
    run, "real_only": run}} (empty without families); runs/reality_selection.json."""
    rc = cfg.reality
    if not rc.families:
        return {}
    protocol = cfg.protocol
    selected = {}
    for k, family in enumerate(rc.families):
        name = RealityConfig.name(family)
        train = _real(cfg, stages, layout.data / f"real_{name}_train", family, rc.envs, protocol.reality_training[k],
                      backend, progress)
        val = _real(cfg, stages, layout.data / f"real_{name}_val", family, rc.val_envs,
                    protocol.reality_validation[k], backend, progress)

        def run_args(out, lr, **fields):
            return TrainArgs(out=out, data=(train,), val=(val,), model="fdm", preset=preset(cfg),
                             batch_size=rc.batch_size, lr=lr, seed=0, resume=out.exists(), progress=progress, **fields)

        finetuned = [_train_run(cfg, stages, out, run_args(out, lr, init=ours, mix_data=training, mix_ratio=rc.mix_ratio,
                                                           epochs=rc.finetune_epochs))
                     for lr in rc.finetune_lrs for out in [layout.runs / f"real_{name}_finetune_lr{lr:g}"]]
        real_only = [_train_run(cfg, stages, out, run_args(out, lr, epochs=rc.real_only_epochs))
                     for lr in learning_rates("fdm", rc.real_only_lr_factors)
                     for out in [layout.runs / f"real_{name}_only_lr{lr:g}"]]
        selected[name] = select_runs({"finetuned": finetuned, "real_only": real_only})
    write_json_atomic(layout.runs / SELECTION, selected)
    chosen = {name: {kind: pathlib.Path(s["chosen"]) for kind, s in sel.items()} for name, sel in selected.items()}
    for runs in chosen.values():
        fit_threshold(stages, runs["finetuned"], validation)
    return chosen


def _scored(models: dict, windows, thresholds: dict, pairs, desc: str) -> dict:
    results = predict_world(models, windows, EvalConfig().batch_size, desc=desc)
    return {"methods": world_metrics(results, thresholds), "paired": paired_metrics(results, list(pairs))}


def score_reality(cfg: ScaleConfig, layout: Layout, stages: Stages, ours: pathlib.Path, chosen: dict,
                  tests: tuple[pathlib.Path, ...], backend: str, progress: bool) -> dict:
    """The reality families' real test sets (collected here, in the scoring stage) and the fine-tuned models on
    the simulated test sets: {family name: {"windows", "models", "real": {"methods", "paired"}, "forgetting":
    {world: {"methods", "paired"}}}}; REPORTING/reality.json."""
    rc = cfg.reality
    if not rc.families:
        return {}
    path = layout.reporting / RESULTS
    real_tests = {RealityConfig.name(family): _real(cfg, stages, layout.reporting / f"test_real_{RealityConfig.name(family)}",
                                                    family, rc.test_envs, cfg.protocol.reality_test[k], backend, progress)
                  for k, family in enumerate(rc.families)}

    def score():
        sim_only = load_model(ours)
        thresholds = {"sim_only": read_failure_threshold(ours)}
        result = {}
        for name, runs in chosen.items():
            finetuned, real_only = load_model(runs["finetuned"]), load_model(runs["real_only"])
            windows = {split: len(open_dataset(layout.data / f"real_{name}_{split}")) for split in ("train", "val")}
            real = open_dataset(real_tests[name])
            ft_thresholds = {**thresholds, "finetuned": read_failure_threshold(runs["finetuned"])}
            result[name] = {
                "windows": {**windows, "test": len(real)},
                "models": {kind: {**checkpoint_provenance(run), "run": run.name,
                                  "learning_rate": json.loads((run / "run.json").read_text())["train_config"]["optim"]["learning_rate"]}
                           for kind, run in runs.items()},
                "real": _scored({"sim_only": sim_only, "finetuned": finetuned, "real_only": real_only,
                                 "const_vel": ConstantVelocityModel()}, real, {}, REAL_PAIRS, f"real {name}"),
                "forgetting": {world: _scored({"sim_only": sim_only, "finetuned": finetuned}, open_dataset(test),
                                              ft_thresholds, [("finetuned", "sim_only")], f"{world} after {name}")
                               for world, test in zip(TEST_WORLDS, tests)},
            }
        write_json_atomic(path, result)

    stages.run("score reality", path.exists(), score)
    return json.loads(path.read_text())
