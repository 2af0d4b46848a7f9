"""`python -m fdm_jax reproduce --scale S`: every result of a scale, from collection to its results page.

Stages, each skipped when its output is complete (OUT/stages.json records the commit that ran it):
1. collect the training data (rounds > 0: the FDM's collect-then-train rounds), the validation set and,
   where Kim et al. plans, its 2D-world training set;
2. train ours and Kim et al. once per learning-rate factor of the scale (the same sweep for both) on the
   same data and keep each one's run with the lowest validation loss; the input ablations at ours' rate;
   Kim et al. for planning on the 2D world at Kim et al.'s rate; the learning curve's points (ours on
   growing subsets of one collection, each by the same rule); the studies (changes to ours' recipe, each
   judged against ours on the validation set); per reality family, ours fine-tuned on safe-only "real"
   collections and a model trained on them alone, each rate chosen on the real validation set
   (`fdm_jax.pipeline.reality`); per platform, its own model on collections shared by every platform
   (`fdm_jax.pipeline.platforms`);
3. fit every run's failure threshold on the validation set;
4. tune every planner's settings on the tuning tile sets (the same grid for each);
5. score, once per method, on the reporting sets, which nothing before this stage opens: the test sets
   (prediction, with paired differences, and the learning curve), the predictability floor and the
   reporting tile sets
   (navigation with the paper's settings and with the tuned ones), and the reality families' real test sets
   (with the fine-tuned models on the simulated test sets: what fine-tuning forgot), and the platforms'
   test sets and probes (every platform's model on every platform's windows);
6. write OUT/results.json and the page OUT/README.md generated from it (`fdm_jax.pipeline.page`).

OUT/
  stages.json, results.json, README.md, curve_losses.png, platform_probes.png
  data/{train | rounds in runs/fdm_rounds, validation, kim_2d_train, curve, real_F_train, real_F_val,
    platform_P_train, platform_P_val}
  runs/{fdm_lr*, kim_lr*, no_*, kim_2d, curve_N, study_NAME, real_F_finetune_lr*, real_F_only_lr*, platform_P},
    runs/selection.json, runs/studies.json, runs/reality_selection.json
  navigation/tuning/seed_S/, navigation/tuning/chosen.json
  reporting/{OPENED, test_W, test_real_F, test_platform_P_W, report/, curve/, curve.json, floor.json,
    navigation/seed_S/, reality.json, platforms.json}
"""

from __future__ import annotations

import dataclasses
import json
import pathlib
from typing import Literal

from fdm_jax.eval.floor import FloorConfig, floor_metrics, twin_windows
from fdm_jax.data import open_dataset
from fdm_jax.eval.report import EvalArgs, EvalConfig, eval_main, load_run, paired_metrics, predict_world
from fdm_jax.eval.plots import training_curves_figure
from fdm_jax.io import OutDir, png_bytes, write_bytes_atomic, write_json_atomic
from fdm_jax.models.const_vel import ConstantVelocityModel
from fdm_jax.models.runs import (checkpoint_provenance, load_model, read_failure_threshold,
                                 read_history)
from fdm_jax.pipeline import page
from fdm_jax.pipeline.config import (ABLATIONS, NAV_WORLDS, PAPER_SETTINGS, PATH_TERM_2HZ, PRETRAINED_RUN,
                                     TEST_WORLDS, PlannerSettings, ScaleConfig, scale_config)
from fdm_jax.pipeline.platforms import FIGURE as PLATFORMS_FIGURE
from fdm_jax.pipeline.platforms import score_platform_navigation, score_platforms, train_platforms
from fdm_jax.pipeline.reality import score_reality, train_reality
from fdm_jax.pipeline.stages import Stages
from fdm_jax.pipeline.steps import (SUMMARY, Layout, collect, fit_threshold, learning_rates, navigate_row,
                                    pooled_rows, preset, select_runs, train)
from fdm_jax.plan.pooled import paired_difference, summarize
from fdm_jax.train.cli import TrainArgs, train_main

CURVE_FIGURE = "curve_losses.png"  # beside the page
# Each navigation planner: the benchmark planner it runs as and whether a learned model drives it.
PLANNER_KIND = {"fdm": "fdm", "pretrained": "fdm", "kim": "kim", "kim_2d": "kim", "heuristic": "heuristic",
                "oracle": "oracle"}


def training_data(cfg: ScaleConfig, layout: Layout, stages: Stages, validation: pathlib.Path, backend: str,
                  progress: bool) -> tuple[pathlib.Path, ...]:
    """The training collections: one of random commands, or the rounds of the FDM's collect-then-train loop
    (its planner drives a rising share of the envs), seeds protocol.training."""
    seeds = cfg.protocol.training
    if not cfg.rounds:
        return (collect(cfg, stages, "train", layout.data / "train", cfg.train_envs, cfg.train_seconds, seeds[0],
                         backend, progress),)
    run = layout.runs / "fdm_rounds"
    stages.run("train fdm_rounds (with their collections)", (run / SUMMARY).exists(), lambda: train_main(TrainArgs(
        out=run, rounds=cfg.rounds, val=(validation,), platform=cfg.platform, envs=cfg.train_envs,
        seconds=cfg.train_seconds, backend=backend, preset=preset(cfg), epochs=cfg.epochs,
        batch_size=cfg.batch_size, planner_share=cfg.planner_share, seed=seeds[0], resume=run.exists(),
        progress=progress)))
    return tuple(run / "rounds" / f"round_{k}" for k in range(cfg.rounds))


def train_models(cfg: ScaleConfig, layout: Layout, stages: Stages, training: tuple[pathlib.Path, ...],
                 validation: pathlib.Path, backend: str, progress: bool) -> dict[str, pathlib.Path]:
    """Stages 2-3: method -> its selected run (fdm, kim, the ablations, kim_2d where it plans)."""
    candidates = {family: [train(cfg, stages, layout.runs / f"{family}_lr{lr:g}", training, (validation,), family,
                                  lr, progress=progress) for lr in learning_rates(family, cfg.lr_factors)]
                  for family in ("fdm", "kim")}
    selection = select_runs(candidates)
    write_json_atomic(layout.runs / "selection.json", selection)
    runs = {family: pathlib.Path(s["chosen"]) for family, s in selection.items()}
    lr = {family: json.loads((runs[family] / "run.json").read_text())["train_config"]["optim"]["learning_rate"]
          for family in runs}
    if cfg.ablations:
        for ablation in ABLATIONS:
            runs[ablation] = train(cfg, stages, layout.runs / ablation, training, (validation,), "fdm", lr["fdm"],
                                    ablation, progress)
    if "kim_2d" in cfg.nav_planners:
        data_2d = collect(cfg, stages, "2d", layout.data / "kim_2d_train", cfg.kim_2d_envs, cfg.kim_2d_seconds,
                           cfg.protocol.kim_2d, backend, progress)
        # Validated on a share of its own envs: the paper trains and selects it on the 2D world alone.
        runs["kim_2d"] = train(cfg, stages, layout.runs / "kim_2d", (data_2d,), (), "kim", lr["kim"],
                                progress=progress)
    for method, run in runs.items():
        if method != "kim_2d":
            fit_threshold(stages, run, validation)
    return runs


def train_curve(cfg: ScaleConfig, layout: Layout, stages: Stages, validation: pathlib.Path, lr: float,
                backend: str, progress: bool) -> dict[int, pathlib.Path]:
    """The learning curve's runs: windows -> ours trained on about that many windows (whole envs) of one
    random-command collection, every point for `cfg.curve.epochs` at `cfg.curve.batch_size` and rate `lr`."""
    if not cfg.curve.windows:
        return {}
    data = collect(cfg, stages, "train", layout.data / "curve", cfg.curve.envs, cfg.curve.seconds,
                    cfg.protocol.curve, backend, progress)
    runs = {}
    for windows in cfg.curve.windows:
        out = layout.runs / f"curve_{windows}"
        stages.run(f"train {out.name}", (out / SUMMARY).exists(), lambda out=out, windows=windows: train_main(
            TrainArgs(out=out, data=(data,), val=(validation,), model="fdm", preset=preset(cfg),
                      epochs=cfg.curve.epochs, batch_size=cfg.curve.batch_size, lr=lr, max_windows=windows, seed=0,
                      resume=out.exists(), progress=progress)))
        runs[windows] = out
    return runs


def run_studies(cfg: ScaleConfig, layout: Layout, stages: Stages, training: tuple[pathlib.Path, ...],
                validation: pathlib.Path, ours: pathlib.Path, progress: bool) -> dict:
    """Each study trained like ours (same data, ours' rate and epochs) with its changes, then judged against
    ours on the validation set: {name: {"changes", "model", "vs_ours": paired differences (study - ours,
    whole envs resampled), with "not_failing"}}; runs/studies.json."""
    path = layout.runs / "studies.json"
    if not cfg.studies:
        return {}
    meta = json.loads((ours / "run.json").read_text())
    lr = meta["train_config"]["optim"]["learning_rate"]
    runs = {}
    for study in cfg.studies:
        out = layout.runs / f"study_{study.name}"
        stages.run(f"train {out.name}", (out / SUMMARY).exists(), lambda out=out, study=study: train_main(
            dataclasses.replace(TrainArgs(out=out, data=training, val=(validation,), model="fdm", preset=preset(cfg),
                                          epochs=cfg.epochs, batch_size=cfg.batch_size, lr=lr, seed=0,
                                          resume=out.exists(), progress=progress), **dict(study.changes))))
        runs[study.name] = out

    def judge():
        windows = open_dataset(validation)
        judged = {}
        for study in cfg.studies:
            results = predict_world({"fdm": load_model(ours), "study": load_model(runs[study.name])}, windows,
                                    EvalConfig().batch_size, desc=study.name)
            judged[study.name] = {"changes": [[k, v] for k, v in study.changes],
                                  "model": checkpoint_provenance(runs[study.name]),
                                  "vs_ours": paired_metrics(results, [("study", "fdm")])["study_vs_fdm"]}
        write_json_atomic(path, judged)

    stages.run("judge studies", path.exists(), judge)
    return json.loads(path.read_text())


def planner_runs(cfg: ScaleConfig, runs: dict[str, pathlib.Path]) -> dict[str, pathlib.Path | None]:
    """Navigation planner -> its model's run (None for the heuristic and the oracle)."""
    with_model = {**runs, **({"pretrained": PRETRAINED_RUN} if cfg.pretrained else {})}
    return {p: with_model.get(p) for p in cfg.nav_planners}


def _row_name(planner: str, settings: PlannerSettings) -> str:
    return f"{planner}__{settings.name}"


def _navigate(cfg: ScaleConfig, out: pathlib.Path, world: str, planner: str, run: pathlib.Path | None,
              settings: PlannerSettings, seed: int, backend: str) -> None:
    """One row (planner with settings) on one tile set into OUT/metrics.json, unless it is there."""
    nav = cfg.navigation
    navigate_row(cfg, out, world, PLANNER_KIND[planner], run, settings, seed, backend, _row_name(planner, settings),
                 nav.kim_2d_timeout_s if planner == "kim_2d" else nav.timeout_s)


def choose_settings(pooled: dict[str, dict]) -> str:
    """The settings name with the highest pooled success, ties broken by fewer failures, then grid order."""
    order = list(pooled)
    return min(order, key=lambda name: (-pooled[name]["success_rate"], pooled[name]["failure_rate"],
                                        order.index(name)))


def tune_planners(cfg: ScaleConfig, layout: Layout, stages: Stages, models: dict[str, pathlib.Path | None],
                  backend: str) -> dict:
    """Stage 4: world -> planner -> {"chosen": settings name, "pooled": {settings name: summary}} over the
    tuning tile sets; every planner gets the same grid (the fitted threshold for learned ones only)."""
    planners = [p for p in models if p != "oracle"]
    chosen_file = layout.tuning / "chosen.json"

    def tune():
        chosen = {}
        dirs = [layout.tuning / f"seed_{seed}" for seed in cfg.protocol.tuning_tiles]
        for world in NAV_WORLDS:
            chosen[world] = {}
            for planner in planners:
                run = models[planner]
                grid = cfg.navigation.grid_for(run is not None and read_failure_threshold(run) is not None)
                for seed, out in zip(cfg.protocol.tuning_tiles, dirs):
                    for settings in grid:
                        _navigate(cfg, out, world, planner, models[planner], settings, seed, backend)
                episodes = pooled_rows(dirs, world, [_row_name(planner, s) for s in grid])
                pooled = {s.name: summarize(episodes[_row_name(planner, s)]) for s in grid}
                chosen[world][planner] = {"chosen": choose_settings(pooled), "pooled": pooled}
        write_json_atomic(chosen_file, chosen)

    stages.run("tune navigation", chosen_file.exists(), tune)
    return json.loads(chosen_file.read_text())


def _settings(name: str) -> PlannerSettings:
    weight, replan, threshold = name.split("_")
    return PlannerSettings(float(weight[1:]), int(replan[1:]), threshold)


def collect_test_sets(cfg: ScaleConfig, layout: Layout, stages: Stages, backend: str,
                      progress: bool) -> tuple[pathlib.Path, ...]:
    """The reporting test sets, one per test world (REPORTING/test_W)."""
    return tuple(collect(cfg, stages, world, layout.reporting / f"test_{world}", cfg.test_envs, cfg.test_seconds,
                          seed, backend, progress) for world, seed in zip(TEST_WORLDS, cfg.protocol.test))


def score_prediction(cfg: ScaleConfig, layout: Layout, stages: Stages, runs: dict[str, pathlib.Path],
                     tests: tuple[pathlib.Path, ...]) -> dict:
    """Evaluates every method and constant velocity on the test sets (with paired differences);
    REPORTING/report/metrics.json."""
    report = layout.reporting / "report"
    predicted = [run for method, run in runs.items() if method != "kim_2d"]
    with_pretrained = predicted + ([PRETRAINED_RUN] if cfg.pretrained else [])

    def named(run: pathlib.Path):
        return ("pretrained", load_model(run, platform=cfg.platform)) if run == PRETRAINED_RUN else load_run(run)

    stages.run("score prediction", (report / "metrics.json").exists(), lambda: eval_main(
        EvalArgs(run=tuple(with_pretrained), test=tests, out=report), load_run=named,
        scale={"name": cfg.name, "training_windows": checkpoint_provenance(runs["fdm"])["train_windows"],
               "commit": ", ".join(stages.commits() or [stages.commit])}))
    return json.loads((report / "metrics.json").read_text())


def score_curve(cfg: ScaleConfig, layout: Layout, stages: Stages, runs: dict[int, pathlib.Path],
                tests: tuple[pathlib.Path, ...]) -> dict:
    """Each curve point scored on the test sets: {"points": {windows: {"model": provenance, "worlds": {W: final
    error, its interval, non-failing error, F1}, "history": per-epoch losses}}}; REPORTING/curve.json."""
    path = layout.reporting / "curve.json"

    def curve():
        points = {}
        for windows, run in runs.items():
            report = layout.reporting / "curve" / run.name
            metrics = eval_main(EvalArgs(run=(run,), test=tests, out=report, const_vel=False))
            points[str(windows)] = {
                "model": checkpoint_provenance(run),
                "worlds": {w: {"final_error_mean": m["fdm"]["final_error_mean"],
                               "final_error_mean_ci95": m["fdm"]["final_error_mean_ci95"],
                               "not_failing_mean": m["fdm"]["split"]["not_failing"]["mean"],
                               "f1": m["fdm"]["f1"], "f1_ci95": m["fdm"]["f1_ci95"]}
                           for w, m in metrics["worlds"].items()},
                "history": [{k: line.get(k) for k in ("epoch", "step", "train_loss", "val_loss")}
                            for line in read_history(run)]}
        histories = {f"{int(w):,} windows": read_history(runs[int(w)]) for w in points}
        write_bytes_atomic(layout.out / CURVE_FIGURE, png_bytes(training_curves_figure(histories)))
        write_json_atomic(path, {"epochs": cfg.curve.epochs, "batch_size": cfg.curve.batch_size, "points": points})

    stages.run("score curve", path.exists() or not runs, curve)
    return json.loads(path.read_text()) if path.exists() else {}


def score_floor(cfg: ScaleConfig, layout: Layout, stages: Stages, runs: dict[str, pathlib.Path]) -> dict:
    """The predictability floor per world and push size, with ours, the pretrained model and constant
    velocity scored on exactly its windows; REPORTING/floor.json."""
    path = layout.reporting / "floor.json"

    def floor():
        models = {"fdm": load_model(runs["fdm"]), "const_vel": ConstantVelocityModel(),
                  **({"pretrained": load_model(PRETRAINED_RUN, platform=cfg.platform)} if cfg.pretrained else {})}
        result = {}
        for push in cfg.floor_pushes_mps:
            fc = FloorConfig(starts_s=cfg.floor_starts_s, push_mps=push, envs=cfg.floor_envs, platform=cfg.platform)
            result[f"{push:g}"] = {world: floor_metrics(twin_windows(fc, world, seed), models)
                                   for world, seed in zip(TEST_WORLDS, cfg.protocol.floor)}
        write_json_atomic(path, result)

    stages.run("score floor", path.exists(), floor)
    return json.loads(path.read_text())


def score_navigation(cfg: ScaleConfig, layout: Layout, stages: Stages, models: dict[str, pathlib.Path | None],
                     tuned: dict, backend: str) -> dict:
    """Every planner with the paper's settings and with its tuned ones (the oracle with the per-step goal
    term at 2 Hz) on the reporting tile sets; pooled rows and paired differences, REPORTING/navigation.json."""
    path = layout.reporting / "navigation.json"
    dirs = [layout.reporting / "navigation" / f"seed_{seed}" for seed in cfg.protocol.reporting_tiles]

    def rows_of(world: str) -> dict[str, tuple[str, PlannerSettings]]:
        rows = {}
        for planner in models:
            if planner == "oracle":
                rows["oracle"] = ("oracle", PATH_TERM_2HZ)
                continue
            rows[f"{planner}_paper"] = (planner, PAPER_SETTINGS)
            rows[f"{planner}_tuned"] = (planner, _settings(tuned[world][planner]["chosen"]))
        return rows

    def score():
        result = {}
        for world in NAV_WORLDS:
            rows = rows_of(world)
            for seed, out in zip(cfg.protocol.reporting_tiles, dirs):
                for planner, settings in dict.fromkeys(rows.values()):
                    _navigate(cfg, out, world, planner, models[planner], settings, seed, backend)
            episodes = pooled_rows(dirs, world, sorted({_row_name(p, s) for p, s in rows.values()}))
            by_row = {name: episodes[_row_name(p, s)] for name, (p, s) in rows.items()}
            result[world] = {
                "rows": {name: {**summarize(e), "planner": rows[name][0], "settings": rows[name][1].name}
                         for name, e in by_row.items()},
                "paired": {f"{a}_vs_{b}": paired_difference(by_row[a], by_row[b], a, b)
                           for a, b in navigation_pairs(list(by_row))},
            }
        write_json_atomic(path, result)

    stages.run("score navigation", path.exists(), score)
    return json.loads(path.read_text())


def navigation_pairs(rows: list[str]) -> list[tuple[str, str]]:
    """The navigation differences a page claims: ours (tuned) against every other planner's tuned row, the
    oracle and ours with the paper's settings; the pretrained model likewise against the heuristic."""
    pairs = []
    for ours in ("fdm_tuned", "pretrained_tuned"):
        if ours not in rows:
            continue
        others = [r for r in rows if r.endswith("_tuned") and r not in ("fdm_tuned", "pretrained_tuned")]
        pairs += [(ours, r) for r in others + ["oracle", ours.replace("_tuned", "_paper")] if r in rows]
    return pairs


def model_cards(cfg: ScaleConfig, runs: dict[str, pathlib.Path], selection: dict) -> dict:
    """method -> what its evaluated checkpoint trained on and how it was chosen."""
    cards = {}
    for method, run in {**runs, **({"pretrained": PRETRAINED_RUN} if cfg.pretrained else {})}.items():
        meta = json.loads((run / "run.json").read_text())
        cards[method] = {"run": str(run), "family": meta["family"],
                         "learning_rate": meta["train_config"]["optim"]["learning_rate"],
                         "failure_threshold": read_failure_threshold(run), **checkpoint_provenance(run)}
    for family, s in selection.items():
        cards[family]["selected_from"] = s["val_loss"]
    return cards


def reproduce(cfg: ScaleConfig, out: pathlib.Path, backend: str = "auto", allow_dirty: bool = False,
              progress: bool = True, stages: Stages | None = None) -> dict:
    """Runs every stage of `cfg` into `out` (module docstring); returns results.json's content."""
    layout = Layout(pathlib.Path(out))
    stages = stages or Stages(layout.out / "stages.json", allow_dirty)
    if layout.opened.exists():
        # Every stage before scoring chooses something; run now, it would choose with the reporting sets seen.
        stages.sealed = (f"{layout.reporting} was already scored (a changed config or a deleted output): a choice "
                         "made now would be made after the reporting sets were seen; reproduce into a fresh --out")
    validation = collect(cfg, stages, "train", layout.data / "validation", cfg.val_envs, cfg.val_seconds,
                          cfg.protocol.validation, backend, progress)
    training = training_data(cfg, layout, stages, validation, backend, progress)
    runs = train_models(cfg, layout, stages, training, validation, backend, progress)
    fdm_lr = json.loads((runs["fdm"] / "run.json").read_text())["train_config"]["optim"]["learning_rate"]
    curve_runs = train_curve(cfg, layout, stages, validation, fdm_lr, backend, progress)
    studies = run_studies(cfg, layout, stages, training, validation, runs["fdm"], progress)
    reality_runs = train_reality(cfg, layout, stages, training, validation, runs["fdm"], backend, progress)
    platform_runs = train_platforms(cfg, layout, stages, fdm_lr, progress, backend)
    models = planner_runs(cfg, runs)
    tuned = tune_planners(cfg, layout, stages, models, backend)
    stages.sealed = None
    layout.reporting.mkdir(parents=True, exist_ok=True)
    layout.opened.touch()
    tests = collect_test_sets(cfg, layout, stages, backend, progress)
    prediction = score_prediction(cfg, layout, stages, runs, tests)
    curve = score_curve(cfg, layout, stages, curve_runs, tests)
    floor = score_floor(cfg, layout, stages, runs)
    navigation = score_navigation(cfg, layout, stages, models, tuned, backend)
    reality = score_reality(cfg, layout, stages, runs["fdm"], reality_runs, tests, backend, progress)
    platforms = score_platforms(cfg, layout, stages, platform_runs, backend, progress)
    if platforms:
        platforms["navigation"] = score_platform_navigation(cfg, layout, stages, platform_runs, backend)
    results = {
        "scale": dataclasses.asdict(cfg), "seeds": {k: list(v) for k, v in cfg.protocol.seeds().items()},
        "commits": stages.commits(), "dirty": stages.dirty(), "stages": stages.log,
        "models": model_cards(cfg, runs, json.loads((layout.runs / "selection.json").read_text())),
        "studies": studies, "prediction": prediction, "curve": curve, "floor": floor, "tuning": tuned, "navigation": navigation,
        "reality": reality, "platforms": platforms,
    }
    write_json_atomic(layout.out / "results.json", results)
    results = json.loads((layout.out / "results.json").read_text())  # the page is rendered from the file as read
    write_bytes_atomic(layout.out / "README.md", page.render(results).encode())
    return results


def publish(out: pathlib.Path, target: pathlib.Path) -> None:
    """Copies a finished scale's page, results.json and the figures beside them into `target` (e.g.
    results/demo), each by rename."""
    out = pathlib.Path(out)
    if not (out / "results.json").exists():
        raise FileNotFoundError(f"{out / 'results.json'} does not exist: run `reproduce --out {out}` to the end first")
    target.mkdir(parents=True, exist_ok=True)
    for name in ("results.json", "README.md", CURVE_FIGURE, PLATFORMS_FIGURE):
        if (out / name).exists():
            write_bytes_atomic(target / name, (out / name).read_bytes())


@dataclasses.dataclass(frozen=True)
class ReproduceArgs:
    """Every result of a scale, from collection to its generated results page (module docstring)."""

    scale: Literal["demo", "medium", "paper"] = "demo"
    """Sizes and protocol (`fdm_jax.pipeline.config.SCALES`): demo (minutes), medium (hours), paper."""
    out: OutDir = pathlib.Path("out")
    """Output directory; an interrupted run continues there."""
    backend: Literal["auto", "mjx", "mujoco"] = "auto"
    """Physics backend; auto: mjx on an accelerator, mujoco on a CPU."""
    allow_dirty: bool = False
    """Run stages from a checkout with uncommitted changes (the page then says so)."""
    publish: OutDir | None = None
    """Also copy the page and results.json into this directory (e.g. results/demo)."""
    progress: bool = True
    """Show progress bars."""


def reproduce_main(args: ReproduceArgs) -> dict:
    results = reproduce(scale_config(args.scale), args.out, args.backend, args.allow_dirty, args.progress)
    if args.publish is not None:
        publish(args.out, args.publish)
    print(page.summary_lines(results))
    print(f"page: {args.out / 'README.md'}")
    return results
