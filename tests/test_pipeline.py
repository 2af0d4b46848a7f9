"""The reproduce pipeline at a tiny scale: every stage runs, the reporting sets are opened only by the scoring
stages, the page is its JSON, and the protocol refuses what would mix tuning with reporting."""

from __future__ import annotations

import dataclasses
import json
import re

import pytest

import fdm_jax.data
import fdm_jax.data.dataset
from fdm_jax.models.runs import checkpoint_provenance
from fdm_jax.pipeline import config as C
from fdm_jax.pipeline import page, reproduce as R, steps
from fdm_jax.pipeline.platforms import readable_by
from fdm_jax.pipeline.stages import DirtyCheckoutError, SealedError, Stages

TINY = C.ScaleConfig(
    name="tiny", protocol=C.protocol_at(90_000, rounds=0, tuning_sets=1, reporting_sets=1, reality_families=1,
                                        platforms=True),
    train_envs=8, train_seconds=9.0, val_envs=4, val_seconds=9.0, test_envs=4, test_seconds=9.0,
    kim_2d_envs=4, kim_2d_seconds=9.0, epochs=1, batch_size=16, lr_factors=(1.0, 0.3), ablations=False,
    floor_envs=2, floor_starts_s=(6.0,), floor_pushes_mps=(1e-3,),
    navigation=C.NavigationConfig(episodes=1, timeout_s=2.0, kim_2d_timeout_s=4.0),
    curve=C.CurveConfig(windows=(20,), envs=8, seconds=9.0, epochs=1, batch_size=16),
    studies=(C.Study("dropout_0", (("model_set", ("dropout=0.0",)),)),),
    nav_planners=("fdm", "heuristic"),
    reality=C.RealityConfig(families=(("ice",),), envs=8, val_envs=8, test_envs=8, seconds=9.0, mix_ratio=1.0,
                            finetune_lrs=(1e-4,), finetune_epochs=1, real_only_lr_factors=(1.0,), real_only_epochs=1,
                            batch_size=16),
    platform_awareness=C.PlatformsConfig(platforms=("quadruped_scripted", "quadruped_quiet"), envs=8, seconds=9.0,
                                         val_envs=4, test_envs=4, epochs=1, batch_size=16, probe_envs=2))
REPORTING_STAGES = ("collect test_", "score ")


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    """The tiny scale run once, recording which stage opened which dataset and ran which tile set."""
    out = tmp_path_factory.mktemp("tiny")
    stages = Stages(out / "stages.json", commit="abc1234")
    opened, navigated = [], []
    patch = pytest.MonkeyPatch()
    real_open, real_navigate = fdm_jax.data.open_dataset, steps.navigate_main

    def recording_open(path, *args, **kwargs):
        opened.append((str(path), stages.current))
        return real_open(path, *args, **kwargs)

    def recording_navigate(args, cfg):
        navigated.append((args.seed, stages.current))
        return real_navigate(args, cfg)

    patch.setattr(fdm_jax.data, "open_dataset", recording_open)
    patch.setattr(fdm_jax.data.dataset, "open_dataset", recording_open)
    patch.setattr(steps, "navigate_main", recording_navigate)
    try:
        results = R.reproduce(TINY, out, backend="mujoco", progress=False, stages=stages)
    finally:
        patch.undo()
    return out, results, opened, navigated


def test_every_stage_runs_and_the_page_is_its_json(tiny_run):
    out, results, _, _ = tiny_run
    assert json.loads((out / "results.json").read_text()) == results
    text = (out / "README.md").read_text()
    assert text == page.render(json.loads((out / "results.json").read_text()))
    for world in C.TEST_WORLDS:
        fdm = results["prediction"]["worlds"][world]["fdm"]
        assert f"{fdm['final_error_mean']:.2f}" in text
        assert set(results["prediction"]["paired"][world]) >= {"fdm_vs_const_vel", "fdm_vs_kim", "fdm_vs_pretrained"}
        assert results["floor"]["0.001"][world]["models"]["fdm"]["final_error_mean_m"] is not None
    for world in C.NAV_WORLDS:
        assert set(results["navigation"][world]["rows"]) == {"fdm_paper", "fdm_tuned", "heuristic_paper",
                                                             "heuristic_tuned"}
        assert "fdm_tuned_vs_heuristic_tuned" in results["navigation"][world]["paired"]
    assert results["seeds"]["test sets"] == list(TINY.protocol.test)
    assert "| test sets | 90200, 90201, 90202, 90203 |" in text
    assert "## Learning curve" in text and f"| {results['curve']['points']['20']['model']['train_windows']:,} |" in text
    real = results["reality"]["ice"]
    assert set(real["real"]["methods"]) == {"sim_only", "finetuned", "real_only", "const_vel"}
    assert set(real["real"]["paired"]) == {"finetuned_vs_sim_only", "real_only_vs_sim_only", "finetuned_vs_real_only"}
    assert set(real["forgetting"]) == set(C.TEST_WORLDS) and real["models"]["finetuned"]["learning_rate"] == 1e-4
    assert results["seeds"]["reality test sets"] == [90800] and "## Reality gap" in text and "| ice | " in text
    plat = results["platforms"]
    for world in C.TEST_WORLDS:
        assert set(plat["worlds"][world]["quadruped_quiet"]["methods"]) == {"quadruped_scripted", "quadruped_quiet",
                                                                              "const_vel"}
        assert set(plat["worlds"][world]["quadruped_quiet"]["paired"]) == {"quadruped_quiet_vs_quadruped_scripted",
                                                                             "quadruped_quiet_vs_const_vel"}
    assert set(plat["probes"]["stairs"]["quadruped_scripted"]["models"]) == {"quadruped_scripted", "quadruped_quiet"}
    assert "## Platform awareness" in text and (out / "platform_probes.png").stat().st_size > 0
    assert set(plat["navigation"]["rows"]) == {"quadruped_scripted", "quadruped_quiet"}
    assert set(plat["navigation"]["paired"]) == {"quadruped_scripted_vs_quadruped_quiet"}
    assert results["seeds"]["platform test sets"] == [90920, 90921, 90922, 90923]
    assert results["commits"] == ["abc1234"] and not results["dirty"]
    assert not re.search(r"session|this machine", text, re.IGNORECASE)


def test_the_model_cards_name_what_each_checkpoint_trained_on(tiny_run):
    out, results, _, _ = tiny_run
    cards = results["models"]
    selection = json.loads((out / "runs" / "selection.json").read_text())
    for family in ("fdm", "kim"):
        losses = selection[family]["val_loss"]
        assert len(losses) == len(TINY.lr_factors)  # the same learning-rate budget for both
        assert cards[family]["run"] == min(losses, key=losses.get)
        assert cards[family]["steps"] == cards[family]["train_windows"] // cards[family]["batch_size"]
    assert cards["pretrained"]["train_windows"] == 96_424
    points = results["curve"]["points"]
    assert list(points) == ["20"]
    for windows, point in points.items():  # one rule: the same epochs and batch for every point
        model = point["model"]
        assert model["train_windows"] >= int(windows) and model["steps"] == model["train_windows"] // 16
        assert set(point["worlds"]) == set(C.TEST_WORLDS) and len(point["history"]) == 1
    assert (out / "curve_losses.png").exists()
    study = results["studies"]["dropout_0"]
    assert json.loads((out / "runs" / "study_dropout_0" / "run.json").read_text())["model_config"]["dropout"] == 0.0
    assert study["model"]["train_windows"] == cards["fdm"]["train_windows"]
    assert set(study["vs_ours"]) >= {"error_difference_m", "error_difference_ci95", "f1_difference", "not_failing"}


def test_reporting_sets_are_opened_only_by_the_scoring_stages(tiny_run):
    out, _, opened, navigated = tiny_run
    reporting = str(out / "reporting")
    for path, stage in opened:
        assert path.startswith(reporting) == (stage is not None and stage.startswith(REPORTING_STAGES)), (path, stage)
    tuning, reported = set(TINY.protocol.tuning_tiles), set(TINY.protocol.reporting_tiles)
    assert {seed for seed, stage in navigated if stage == "tune navigation"} == tuning
    assert {seed for seed, stage in navigated if stage == "score navigation"} == reported
    assert {seed for seed, stage in navigated if stage == "score platform navigation"} == reported
    assert {stage for _, stage in navigated} == {"tune navigation", "score navigation", "score platform navigation"}


def test_a_rerun_skips_every_stage_and_a_new_choice_after_scoring_is_refused(tiny_run, tmp_path):
    out, results, _, _ = tiny_run
    stages = Stages(out / "stages.json", commit="def5678")
    again = R.reproduce(TINY, out, backend="mujoco", progress=False, stages=stages)
    assert again["commits"] == ["abc1234"]  # nothing ran again
    wider = dataclasses.replace(TINY, lr_factors=(1.0, 0.3, 0.1))
    with pytest.raises(SealedError, match="fresh --out"):
        R.reproduce(wider, out, backend="mujoco", progress=False, stages=stages)


def test_a_dirty_checkout_runs_only_when_allowed(tmp_path):
    stages = Stages(tmp_path / "stages.json", commit="abc1234+dirty")
    with pytest.raises(DirtyCheckoutError, match="--allow-dirty"):
        stages.run("a", False, lambda: None)
    allowed = Stages(tmp_path / "stages.json", allow_dirty=True, commit="abc1234+dirty")
    allowed.run("a", False, lambda: None)
    assert allowed.dirty() and json.loads((tmp_path / "stages.json").read_text())["a"]["commit"] == "abc1234+dirty"


def test_the_protocol_keeps_its_sets_apart():
    with pytest.raises(ValueError, match="seed 90200 is both"):
        dataclasses.replace(TINY.protocol, floor=(90200, 1, 2, 3))
    with pytest.raises(ValueError, match="below 10,000"):
        C.protocol_at(500, rounds=0, tuning_sets=1, reporting_sets=1)
    with pytest.raises(ValueError, match="one per round"):
        dataclasses.replace(TINY, rounds=2)
    with pytest.raises(ValueError, match="paper's settings"):
        C.NavigationConfig(grid=(C.PATH_TERM_2HZ,))
    with pytest.raises(ValueError, match="reality_training holds 1 seeds for 2 reality families"):
        dataclasses.replace(TINY, reality=dataclasses.replace(TINY.reality, families=(("ice",), ("soft",))))
    with pytest.raises(ValueError, match="the same tuning budget"):
        dataclasses.replace(TINY.reality, finetune_lrs=(1e-4, 3e-5))
    for scale in C.SCALES.values():
        seeds = [s for group in scale.protocol.seeds().values() for s in group]
        assert len(seeds) == len(set(seeds))


def test_a_model_reads_only_the_windows_of_robots_with_its_joints():
    assert readable_by(C.PLATFORMS, "quadruped_quiet") == ("quadruped_scripted", "quadruped_quiet")
    assert readable_by(C.PLATFORMS, "wheeled") == ("wheeled",)


def test_choose_settings_prefers_success_then_fewer_failures_then_the_grid_order():
    pooled = {"a": {"success_rate": 0.5, "failure_rate": 0.2}, "b": {"success_rate": 0.5, "failure_rate": 0.1},
              "c": {"success_rate": 0.4, "failure_rate": 0.0}}
    assert R.choose_settings(pooled) == "b"
    assert R.choose_settings({"a": pooled["a"], "d": pooled["a"]}) == "a"


def test_checkpoint_provenance_counts_what_the_best_checkpoint_saw():
    # The committed rounds model is its epoch-16 checkpoint: rounds 0-1 only, 13 then 25 steps an epoch.
    rounds = C.PRETRAINED_RUN.parent / "model"
    assert checkpoint_provenance(rounds) == {"epoch": 16, "train_windows": 53_159, "steps": 8 * 13 + 8 * 25,
                                             "samples": 304 * 2048, "batch_size": 2048}
