"""The one-off studies of experiments/ at a tiny size: navigation pooled over tile sets, the straight stair
walks, the candidate probes and the fine-tune on the planner's own candidates."""

import dataclasses
import importlib.util
import json
import pathlib
import sys

import numpy as np
import pytest

import fdm_jax

ROOT = pathlib.Path(__file__).resolve().parents[1]


def load_experiment(name: str):
    spec = importlib.util.spec_from_file_location(f"experiments_{name}", ROOT / "experiments" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up while the file runs
    spec.loader.exec_module(module)
    return module


def load_experiment_with_siblings(name: str):
    """An experiment that imports its siblings in experiments/ (on the path when it runs as a script)."""
    if str(ROOT / "experiments") not in sys.path:
        sys.path.insert(0, str(ROOT / "experiments"))
    return load_experiment(name)


def test_stair_climbs_scores_the_committed_model_on_straight_walks():
    stair_climbs = load_experiment("stair_climbs")
    args = stair_climbs.StairClimbArgs(run=ROOT / "experiments" / "results" / "medium" / "model", speeds=(0.5,),
                                       episodes=4)
    walks = stair_climbs.straight_walks(args)["0.5 m/s"]
    assert sum(k["tiles"] for name, k in walks.items() if name != "stair_tiles") == 4
    for name, k in walks.items():
        if name == "stair_tiles":
            assert all(0.0 <= p <= 1.0 for _, _, p in k) and len(k) == walks["stairs"]["tiles"]
        else:
            assert 0 <= k["climbed"] <= k["tiles"]


def _navigation_dir(tmp_path, seed: int, outcomes: dict[str, str], name: str | None = None) -> pathlib.Path:
    """A navigate output directory for nav3d whose rows ended as ``outcomes`` (S success, F failed, T timed
    out, one letter per episode), all on the same tiles of ``seed``."""
    n = len(next(iter(outcomes.values())))
    runs = {row: {"seed": seed, "kinds": ["stairs", "ramp"] * (n // 2), "params": [0.2, 20.0] * (n // 2),
                  "success": [c == "S" for c in s], "failed": [c == "F" for c in s]} for row, s in outcomes.items()}
    out = tmp_path / (name or f"navigation_seed{seed}")
    out.mkdir()
    (out / "metrics.json").write_text(json.dumps({"worlds": {"nav3d": {row: {} for row in runs}},
                                                  "runs": {"nav3d": runs}}))
    return out


def test_pooled_navigation_sums_tile_sets_and_pairs_rows(tmp_path):
    pool = load_experiment("pool_navigation")
    dirs = (_navigation_dir(tmp_path, 0, {"heuristic_path_term": "SSFT", "fdm": "SSSS", "only_here": "SSSS"}),
            _navigation_dir(tmp_path, 1, {"heuristic_path_term": "SFFT", "fdm": "FSTS"}))
    pooled = pool.main(pool.PoolArgs(dirs=dirs, out=tmp_path / "pooled"))["worlds"]["nav3d"]
    assert set(pooled) == {"heuristic_path_term", "fdm"}, "rows missing from a tile set are not pooled"
    fdm = pooled["fdm"]
    assert fdm["seeds"] == [0, 1] and fdm["episodes"] == 8 and fdm["successes"] == 6
    assert fdm["failure_rate"] == 1 / 8 and fdm["timeout_rate"] == 1 / 8
    # Episode by episode: fdm alone solves 4 (seed 0: F, T; seed 1: F, T), the heuristic alone 1 (seed 1's first).
    assert fdm["vs_reference"]["wins"] == 4 and fdm["vs_reference"]["losses"] == 1
    assert fdm["vs_reference"]["difference"] == 3 / 8
    assert fdm["vs_reference"]["failure_difference"] == (1 - 3) / 8  # fdm fails once, the heuristic three times
    lo, hi = fdm["vs_reference"]["ci95"]
    assert lo < 3 / 8 < hi
    assert "vs_reference" not in pooled["heuristic_path_term"]
    assert "| nav3d | fdm | 0, 1 | 8 (1) | 75.0 [" in (tmp_path / "pooled" / "pooled.md").read_text()


def test_pooled_navigation_averages_a_rows_draws_per_tile(tmp_path):
    pool = load_experiment("pool_navigation")
    dirs = (_navigation_dir(tmp_path, 0, {"heuristic_path_term": "SSFF", "fdm": "SSSF", "fdm_draw1": "SFST"}),
            _navigation_dir(tmp_path, 1, {"heuristic_path_term": "SFFT", "fdm": "FSTS", "fdm_draw1": "FSSS"}))
    pooled = pool.main(pool.PoolArgs(dirs=dirs, out=tmp_path / "pooled", draws=("_draw1",)))["worlds"]["nav3d"]
    assert set(pooled) == {"heuristic_path_term", "fdm"}, "a draw pools into its row"
    fdm = pooled["fdm"]
    assert fdm["episodes"] == 16 and fdm["draws"] == 2 and fdm["successes"] == 10
    assert fdm["failure_rate"] == 4 / 16 and fdm["timeout_rate"] == 2 / 16
    # Per tile, fdm's mean over its two draws minus the heuristic's one: 1-1, .5-1, 1-0, 0-0 on seed 0,
    # 0-1, 1-0, .5-0, 1-0 on seed 1.
    assert fdm["vs_reference"]["difference"] == pytest.approx((0 - .5 + 1 + 0 - 1 + 1 + .5 + 1) / 8)
    assert fdm["vs_reference"]["wins"] == 4 and fdm["vs_reference"]["losses"] == 2
    lo, hi = fdm["success_ci95"]
    assert lo < 10 / 16 < hi
    assert pooled["heuristic_path_term"]["draws"] == 1
    moved = _navigation_dir(tmp_path, 2, {"fdm": "SS", "fdm_draw1": "SS"})
    metrics = json.loads((moved / "metrics.json").read_text())
    metrics["runs"]["nav3d"]["fdm_draw1"]["params"] = [0.3, 20.0]
    (moved / "metrics.json").write_text(json.dumps(metrics))
    with pytest.raises(ValueError, match="a draw of row fdm ran on other tiles"):
        pool.main(pool.PoolArgs(dirs=(moved, _navigation_dir(tmp_path, 3, {"fdm": "SS", "fdm_draw1": "SS"})),
                                out=tmp_path / "pooled", reference="fdm", draws=("_draw1",)))


def test_pooled_navigation_refuses_repeated_or_unpaired_tiles(tmp_path):
    pool = load_experiment("pool_navigation")
    same = (_navigation_dir(tmp_path, 0, {"fdm": "SS"}), _navigation_dir(tmp_path, 0, {"fdm": "SF"}, name="again"))
    with pytest.raises(ValueError, match="repeat"):
        pool.main(pool.PoolArgs(dirs=same, out=tmp_path / "pooled"))
    with pytest.raises(ValueError, match="reference row 'heuristic_path_term' is not among the rows"):
        pool.main(pool.PoolArgs(dirs=same[:1] + (_navigation_dir(tmp_path, 5, {"fdm": "SS"}),),
                                out=tmp_path / "pooled"))
    other = _navigation_dir(tmp_path, 1, {"fdm": "SS", "heuristic_path_term": "SS"})
    metrics = json.loads((other / "metrics.json").read_text())
    metrics["runs"]["nav3d"]["heuristic_path_term"]["params"] = [0.3, 20.0]
    (other / "metrics.json").write_text(json.dumps(metrics))
    first = _navigation_dir(tmp_path, 2, {"fdm": "SS", "heuristic_path_term": "SS"})
    with pytest.raises(ValueError, match="different tiles"):
        pool.main(pool.PoolArgs(dirs=(first, other), out=tmp_path / "pooled"))


def _probes(candidates_module, fdm_failure, oracle_failure, terminal_xy, labels):
    """Probes of P events with C + 1 candidates over T = 2 steps whose oracle ends at terminal_xy [P, C+1, 2]
    (the FDM 0.3 m beside it), goal (4, 0) m ahead."""
    oracle_pose = np.zeros(np.shape(oracle_failure) + (4,))
    oracle_pose[..., -1, :2] = terminal_xy
    fdm_pose = oracle_pose.copy()
    fdm_pose[..., -1, 1] += 0.3
    p = len(labels)
    commands = np.zeros(oracle_pose.shape[:-1] + (3,))
    return candidates_module.Probes(np.array(labels), np.zeros(p), np.tile([4.0, 0.0], (p, 1)),
                                    np.full((p, 2), np.nan), commands, fdm_pose, np.asarray(fdm_failure, float),
                                    oracle_pose, np.asarray(oracle_failure, float), np.arange(p),
                                    np.zeros((p, 3)), {}, 0.5)


def test_candidate_scores_worked_example():
    candidates = load_experiment("candidates")
    probes = _probes(
        candidates,
        # Event 0: the executed plan (first) fails under the oracle; event 1: the FDM flags every candidate.
        fdm_failure=[[[0.1, 0.2], [0.9, 0.9], [0.1, 0.1], [0.6, 0.7]],
                     [[0.1, 0.6], [0.8, 0.8], [0.8, 0.95], [0.8, 0.8]]],
        oracle_failure=[[[0.0, 1.0], [0.0, 1.0], [0.0, 0.0], [0.0, 0.0]],
                        [[0.0, 0.0], [0.0, 0.0], [0.5, 1.0], [0.0, 0.25]]],
        terminal_xy=[[[1, 0], [1, 0], [1, 0], [1, 0]], [[1, 0], [3, 0], [1, 0], [1, 0]]],
        labels=["stairs", "ramp"])
    scores = candidates.score_by_kind(probes)
    s = scores["all"]
    # Random candidates: FDM flags T F T | T T T against the oracle's T F F | F T F.
    assert (s["candidates"], s["precision"], s["recall"]) == (6, 0.4, 1.0)
    assert s["f1"] == pytest.approx(4 / 7) and s["false_alarm_rate"] == 0.75
    assert s["plan_fails"] == 0.5 and s["blocked"] == 0.5 and s["no_safe_candidate"] == 0.0
    # Event 1's plan the FDM rates risky and the oracle safe; event 0's the other way round.
    assert (s["plan_rated_risky"], s["plan_fails_rated_risky"], s["plan_fails_rated_safe"]) == (0.5, 0.0, 1.0)
    assert scores["stairs"]["plan_fails_rated_risky"] is None
    # Event 1's executed plan ends 3 m from the goal, its safe first candidate 1 m.
    assert s["better_safe_candidate"] == 0.5
    assert s["terminal_gap_m"]["mean"] == pytest.approx(0.3) and s["oracle_step_gap_m"] is None
    assert scores["stairs"]["plan_fails"] == 1.0 and scores["ramp"]["blocked"] == 1.0
    # Event 0's one accepted candidate (the second random one) is safe and ends 1 m nearer the goal; event 1
    # has none. The oracle picks 1 m and 3 m of progress.
    assert s["pick_fails"] == 0.0 and s["pick_progress_m"] == pytest.approx(1.0)
    assert s["oracle_pick_progress_m"] == pytest.approx(2.0) and scores["ramp"]["pick_fails"] is None
    # Flagging above 0.85 (halfway between 0.9 and 0.8) instead of 0.5 keeps both true risks, no false alarm.
    assert s["f1_optimal_threshold"]["threshold"] == pytest.approx(0.85) and s["f1_optimal_threshold"]["f1"] == 1.0
    assert "| ramp | 1 |" in candidates.report(scores, candidates.CandidateArgs(run=ROOT, out=ROOT), 1.0)


def test_candidates_probe_the_planner_against_the_oracle(tmp_path):
    candidates = load_experiment("candidates")
    from fdm_jax.plan.episodes import BenchmarkConfig

    args = candidates.CandidateArgs(run=ROOT / "experiments" / "results" / "medium" / "model", out=ROOT,
                                    episodes=2, batch_envs=2, replan_ticks=25, every=2, candidates=4, clones=2,
                                    chunk=2)
    probes = candidates.probe_candidates(args, BenchmarkConfig(timeout_s=2.0))
    p = len(probes.label)
    assert p == 4 and probes.time_s.tolist() == [0.0, 1.0] * 2  # events 0 and 2 of both episodes
    assert probes.fdm_pose.shape == probes.oracle_pose.shape == (p, 5, 10, 4)
    assert probes.commands.shape == (p, 5, 10, 3)
    shares = probes.oracle_failure
    assert set(np.unique(shares)) <= {0.0, 0.5, 1.0} and (np.diff(shares, axis=-1) >= 0).all()
    assert ((0 <= probes.fdm_failure) & (probes.fdm_failure <= 1)).all()
    # The clones start from the robots' true states at the event: the executed plan's first step is the loop's.
    assert candidates.score(probes)["oracle_step_gap_m"] < 0.05
    candidates.write_probes(tmp_path / "probes.npz", probes)
    again = candidates.read_probes(tmp_path / "probes.npz")
    assert candidates.score(again) == candidates.score(probes)
    assert again.observation["height_scan"].shape == (p, 60, 46) and again.pose_world.shape == (p, 3)
    # The probed loop is the planner the settings name: the fallback and the grade reach its MPPI config.
    from fdm_jax.plan.navigate import setup_benchmark
    fallback = dataclasses.replace(args, unsafe_plan="least_risky", risk_grade=1000.0)
    row_cfg = setup_benchmark(candidates.navigate_args(fallback)).rows[candidates.ROW]
    assert (row_cfg.unsafe_plan, row_cfg.rewards.risk_grade) == ("least_risky", 1000.0)
    with pytest.raises(ValueError, match="--perturbation"):
        candidates.CandidateArgs(run=ROOT, out=ROOT, perturbation=0.0)
    with pytest.raises(ValueError, match="--windows needs --clones 1"):
        candidates.CandidateArgs(run=ROOT, out=ROOT, windows=tmp_path / "w")
    with pytest.raises(ValueError, match="--candidates 600: the planner samples only 512"):
        candidates.probe_candidates(dataclasses.replace(args, candidates=600))


def test_candidates_forecast_again_and_become_training_windows(tmp_path):
    candidates = load_experiment("candidates")
    from fdm_jax.data import open_dataset
    from fdm_jax.plan.episodes import BenchmarkConfig

    args = candidates.CandidateArgs(run=ROOT / "experiments" / "results" / "medium" / "model",
                                    out=tmp_path / "first", episodes=2, batch_envs=2, replan_ticks=25, every=2,
                                    candidates=4, clones=1, chunk=2, windows=tmp_path / "windows")
    first = candidates.main(args, BenchmarkConfig(timeout_s=2.0))
    probes = candidates.read_probes(tmp_path / "first" / "probes.npz")
    # The saved observations give the same forecasts the planning loop's histories gave.
    again = candidates.main(dataclasses.replace(args, out=tmp_path / "again", probes=tmp_path / "first",
                                                windows=None, every=99, thresholds=(0.01, 0.99)))
    assert again["args"]["every"] == 2  # the probing settings are the earlier call's
    low, high = again["threshold_sweep"]["0.01"], again["threshold_sweep"]["0.99"]
    assert low["fdm_risky_share"] >= again["scores"]["all"]["fdm_risky_share"] >= high["fdm_risky_share"]
    assert "| 0.99 |" in (tmp_path / "again" / "candidates.md").read_text()
    forecast = candidates.read_probes(tmp_path / "again" / "probes.npz")
    np.testing.assert_allclose(forecast.fdm_failure, probes.fdm_failure, atol=1e-5)
    np.testing.assert_allclose(forecast.fdm_pose, probes.fdm_pose, atol=1e-4)
    assert again["scores"]["all"]["oracle_risky_share"] == first["scores"]["all"]["oracle_risky_share"]
    # Every probed candidate is one window: observation, commands, the single clone's outcome.
    windows = open_dataset(tmp_path / "windows")
    p, k = probes.commands.shape[:2]
    assert len(windows) == p * k and windows.platform == "quadruped_scripted"
    assert set(windows.fields) == {"t0", "env_id", "pose_world_t0", "commands", "future_pose", "future_failure",
                                   "history_state", "history_proprio", "history_base_vel", "height_scan", "lidar"}
    row = 1 * k + 3  # event 1, candidate 3
    np.testing.assert_array_equal(windows.column("commands")[row], probes.commands[1, 3])
    np.testing.assert_array_equal(windows.column("future_pose")[row], probes.oracle_pose[1, 3])
    np.testing.assert_array_equal(windows.column("height_scan")[row], probes.observation["height_scan"][1])
    assert windows.column("t0")[row] == 50 and windows.column("env_id")[row] == probes.episode[1]
    np.testing.assert_array_equal(windows.column("future_failure"), probes.oracle_failure.reshape(p * k, -1) > 0.5)
    with pytest.raises(ValueError, match="--windows .* exists"):
        candidates.main(args)
    with pytest.raises(ValueError, match="holds 4 clones per candidate"):
        candidates.CandidateArgs(run=ROOT, out=ROOT, probes=tmp_path / "first",
                                 windows=tmp_path / "w").probing({**first["args"], "clones": 4})
    with pytest.raises(ValueError, match="--thresholds"):
        candidates.CandidateArgs(run=ROOT, out=ROOT, thresholds=(1.5,))
    with pytest.raises(ValueError, match="is --probes"):
        candidates.CandidateArgs(run=ROOT, out=tmp_path / "first", probes=tmp_path / "first")


def test_committed_models_load_and_the_candidate_model_is_a_fine_tune_of_the_prediction_model():
    import jax

    medium = ROOT / "experiments" / "results" / "medium"
    prediction, planning = fdm_jax.load_model(medium / "model"), fdm_jax.load_model(medium / "model_candidates")
    assert prediction.num_params == planning.num_params == 1_076_172
    assert prediction.input_shapes == planning.input_shapes and planning.config == prediction.config
    run = json.loads((medium / "model_candidates" / "run.json").read_text())
    assert run["init"].endswith("runs/fdm")  # fine-tuned from the committed model's run
    differ = jax.tree.map(lambda a, b: bool(np.any(np.asarray(a) != np.asarray(b))), prediction.variables,
                          planning.variables)
    assert any(jax.tree.leaves(differ))


def test_the_risk_threshold_is_the_highest_whose_pick_stays_within_the_budget():
    candidate_training = load_experiment_with_siblings("candidate_training")
    sweep = {"0.05": {"pick_fails": 0.02}, "0.1": {"pick_fails": 0.04}, "0.15": {"pick_fails": 0.12},
             "0.2": {"pick_fails": 0.03}, "0.3": {"pick_fails": None}}
    assert candidate_training.choose_threshold(sweep, budget=0.05) == 0.2
    assert candidate_training.choose_threshold(sweep, budget=0.01) == 0.05  # none within: the most careful


def test_candidate_training_fine_tunes_on_the_planners_candidates_and_navigates(tmp_path):
    candidate_training = load_experiment_with_siblings("candidate_training")
    from fdm_jax.data import open_dataset
    from fdm_jax.data.collect import CollectArgs, collect_main
    from fdm_jax.models.runs import THRESHOLD_FILE, best_checkpoint_epoch, read_run_meta
    from fdm_jax.plan.episodes import BenchmarkConfig
    from fdm_jax.data.dataset import ConcatDataset
    from fdm_jax.train.losses import FDMLossConfig
    from fdm_jax.train.synthetic import SMALL_FDM_CONFIG
    from fdm_jax.train.trainer import TrainConfig, fit

    tiny = candidate_training.Scale(episodes=2, candidates=4, validation_every=2, validation_clones=2, val_envs=2,
                                    val_seconds=6.0, val_windows_per_env_s=1.0, epochs=1, batch_size=16, lr=1e-4)
    candidate_training.SCALES["tiny"] = tiny
    base = tmp_path / "runs" / "fdm"
    for name, seed in (("round_0", 0), ("round_1", 1), ("validation", 500)):
        collect_main(CollectArgs(platform="quadruped_scripted", world="train", out=base / "rounds" / name, envs=2,
                                 seconds=6.0, backend="mujoco", seed=seed, progress=False))
    # A small rounds model stands in for the medium one: the fine-tune takes its architecture (--init).
    rounds = ConcatDataset([open_dataset(base / "rounds" / name) for name in ("round_0", "round_1")])
    validation = open_dataset(base / "rounds" / "validation")
    fit("fdm", SMALL_FDM_CONFIG, FDMLossConfig(), TrainConfig(epochs=1, batch_size=16, progress=False), rounds,
        np.arange(len(rounds)), validation, np.arange(len(validation)), base)
    # The planner's fitted threshold, as `threshold` writes it (these few windows hold no failure to fit on).
    (base / THRESHOLD_FILE).write_text(json.dumps({"threshold": 0.3, "checkpoint_epoch": best_checkpoint_epoch(base)}))
    args = candidate_training.CandidateTrainingArgs(out=tmp_path, scale="tiny", backend="mujoco", allow_dirty=True)
    result = candidate_training.run_candidate_training(args, BenchmarkConfig(timeout_s=2.0))
    tuned = read_run_meta(tmp_path / "runs" / "fdm_candidates")
    assert tuned["init"] == str(base) and tuned["model_config"] == read_run_meta(base)["model_config"]
    assert tuned["data"]["data"] == [str(base / "rounds" / "round_1"), str(tmp_path / "data" / "candidates_s200"),
                                     str(tmp_path / "data" / "candidates_s201")]
    assert tuned["data"]["val"] == [str(base / "rounds" / "validation"), str(tmp_path / "data" / "nav3d_val")]
    assert len(open_dataset(tmp_path / "data" / "candidates_s200")) % (tiny.candidates + 1) == 0
    choice = json.loads((tmp_path / "candidates" / "risk_threshold.json").read_text())
    assert result["risk_threshold"] == choice["risk_threshold"] == candidate_training.choose_threshold(
        json.loads((tmp_path / "candidates" / "validation_s100_fdm_candidates" / "candidates.json").read_text())[
            "threshold_sweep"])
    runs = json.loads((tmp_path / "navigation" / "metrics.json").read_text())["runs"]
    for world in ("nav2d", "nav3d"):
        for name, unsafe_plan in candidate_training.ROWS.items():
            row = runs[world][name]
            assert row["risk_threshold"] == result["risk_threshold"] and row["unsafe_plan"] == unsafe_plan
            assert row["run"] == str(tmp_path / "runs" / "fdm_candidates")
            assert result["rows"][world][name]["episodes"] == 2
    stages = json.loads((tmp_path / "report" / "stages.json").read_text())
    assert {"collect nav3d_val", "probe candidates_s201", "train fdm_candidates", "navigate nav3d " +
            candidate_training.ROW} <= set(stages)
    candidate_training.run_candidate_training(args, BenchmarkConfig(timeout_s=2.0))  # complete: nothing is redone
    assert json.loads((tmp_path / "report" / "stages.json").read_text()) == stages


def test_policy_tuning_scores_each_finished_chunk_once_by_its_steps(tmp_path):
    policy_tuning = load_experiment("policy_tuning")
    run = tmp_path / "run"
    for chunk, steps in (("000", 5), ("001", 10), ("002", None)):  # chunk 002 still training
        (run / "chunks" / chunk).mkdir(parents=True)
        if steps is not None:
            (run / "chunks" / chunk / "done.json").write_text(json.dumps({"total_steps": steps}))
    log = tmp_path / "tuning.jsonl"
    assert policy_tuning.unscored(run, log) == [run / "chunks" / "000", run / "chunks" / "001"]
    log.write_text(json.dumps({"steps": 5, "policy": "elsewhere/000"}) + "\n")  # scored before the run moved
    assert policy_tuning.unscored(run, log) == [run / "chunks" / "001"]


def test_policy_tuning_chooses_among_the_checkpoints_that_meet_the_goals_the_best_climber():
    policy_tuning = load_experiment("policy_tuning")

    def line(name, falls=0, tracking=0.3, low=(10, 10, 10), high=(5, 5, 5)):
        return {"policy": name, "flat_falls": falls, "const_vel_final_error_m": tracking, "stairs_0.15": list(low),
                "stairs_0.20": list(high)}
    lines = [line("falls", falls=1, high=(10, 10, 10)), line("drifts", tracking=0.36, high=(10, 10, 10)),
             line("stubs", low=(10, 9, 9), high=(10, 10, 10)), line("climbs", high=(9, 9, 9)),
             line("tracks", tracking=0.25, high=(8, 9, 9)), line("tracks less", tracking=0.32, high=(9, 9, 9))]
    assert policy_tuning.choose(lines)["policy"] == "climbs"  # the most 0.20 m crossings, then tracking
    assert policy_tuning.choose(lines[:3]) is None


def test_policy_tuning_chooses_the_quiet_policy_that_walks_with_the_least_effort_whatever_it_climbs():
    policy_tuning = load_experiment("policy_tuning")

    def line(name, falls=0, tracking=0.3, energy=1.0):
        return {"policy": name, "platform": "quadruped_quiet", "flat_falls": falls, "const_vel_final_error_m": tracking,
                "energy_per_tick": energy, "stairs_0.15": [0, 0, 0], "stairs_0.20": [0, 0, 0]}
    lines = [line("falls", falls=1, energy=0.1), line("drifts", tracking=0.4, energy=0.2), line("strains", energy=2.0),
             line("quiet", energy=0.5), line("quiet, tracks better", tracking=0.2, energy=0.5)]
    assert policy_tuning.choose(lines)["policy"] == "quiet, tracks better"
    assert policy_tuning.choose(lines[:2]) is None


def test_the_locomotion_page_keeps_what_it_measured_and_measures_each_policy_beside_its_own_gait(tmp_path, monkeypatch):
    import copy
    import shutil

    page = load_experiment("locomotion")
    committed = ROOT / "experiments" / "results" / "locomotion"
    shutil.copy(committed / "results.json", tmp_path / "results.json")
    figures = json.loads((committed / "results.json").read_text())["platforms"]["quadruped_scripted"]
    measured = []
    monkeypatch.setattr(page, "evaluate_platform",
                        lambda platform, cfg: measured.append(getattr(platform, "name", platform)) or copy.deepcopy(figures))
    monkeypatch.chdir(ROOT)  # the committed entries name their runs relative to the repository
    chunks = tuple(pathlib.Path(f"experiments/results/locomotion/policy_quadruped_terrain/chunks/{c}") for c in ("002", "004"))
    page.main(page.LocomotionPageArgs(out=tmp_path, policy=chunks))
    assert measured == []  # every entry is the committed one
    assert (tmp_path / "README.md").read_text() == (committed / "README.md").read_text()
    # A quiet run's policy brings its own gait, the blind trot, measured beside it and paired with it.
    quiet = tmp_path / "quiet"
    shutil.copytree(chunks[0], quiet)
    meta = json.loads((quiet / "policy.json").read_text())
    meta["train_config"]["env"]["platform"] = "quadruped_quiet"
    (quiet / "policy.json").write_text(json.dumps(meta))
    results = page.main(page.LocomotionPageArgs(out=tmp_path, policy=chunks + (quiet,)))
    assert measured == ["quadruped_quiet", "quadruped_quiet"]  # the blind trot, then the policy over it
    assert results["policies"]["quadruped_quiet_learned_15M"]["baseline"] == "quadruped_quiet"
    assert "residual over `quadruped_quiet`" in (tmp_path / "README.md").read_text()
