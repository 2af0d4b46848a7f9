"""The platforms stages of a scale (`PlatformsConfig`): does each platform's model learn its own robot?

Before the reporting sets are opened: per platform, the training and validation collections of the
training world at the protocol's platform seeds (the same worlds, spawns and command schedules for every
platform), and its model trained by one rule at ours' selected learning rate, its failure threshold fitted
on its own validation set. In the scoring stage: per platform and test world a test set (again the same
seeds for every platform), on which every platform's model that reads its windows (the same joints: a
quadruped's model cannot read the wheeled robot's proprioception) and constant velocity are scored, with
each platform's own model paired against every other on that platform's windows; and the probes, the same
command sequence on the same terrain for every platform: a pure sideways command on flat ground (what
lateral travel each model predicts for each robot) and a walk at a stair flight (what failure each model
predicts). REPORTING/platforms.json; the probes' figure beside the page. Then every platform's robot plans
with its own model on the nav3d reporting tile sets (the paper's settings, the same tiles for every robot):
REPORTING/platform_navigation.json.

OUT/data/platform_P_{train,val}, OUT/runs/platform_P, OUT/reporting/test_platform_P_W,
OUT/reporting/platforms.json, OUT/reporting/navigation_platforms/seed_S, OUT/reporting/platform_navigation.json,
OUT/platform_probes.png
"""

from __future__ import annotations

import itertools
import json
import pathlib

import numpy as np

from fdm_jax.data import open_dataset
from fdm_jax.data import windows as windows_lib
from fdm_jax.data.collect import window_config
from fdm_jax.eval.locomotion import stairs_course
from fdm_jax.eval.report import EvalConfig, paired_metrics, predict_world, world_metrics
from fdm_jax.io import png_bytes, write_bytes_atomic, write_json_atomic
from fdm_jax.models.const_vel import ConstantVelocityModel
from fdm_jax.models.runs import checkpoint_provenance, load_model, read_failure_threshold
from fdm_jax.pipeline.config import PAPER_SETTINGS, TEST_WORLDS, ScaleConfig
from fdm_jax.pipeline.stages import Stages
from fdm_jax.pipeline.steps import SUMMARY, Layout, collect, fit_threshold, navigate_row, pooled_rows, preset
from fdm_jax.plan.pooled import paired_difference, summarize
from fdm_jax.robots.platforms import get_platform
from fdm_jax.sim.rollout import COMMAND_HOLD_TICKS, Simulator
from fdm_jax.terrain import build_world
from fdm_jax.train.cli import TrainArgs, train_main

RESULTS = "platforms.json"
NAVIGATION = "platform_navigation.json"
NAVIGATION_WORLD = "nav3d"  # ramps and stairs: what the platforms can climb differs

FIGURE = "platform_probes.png"
# Probe commands (vx, vy, yaw rate), held from the window's start for its 5 s horizon, after a second of
# history under the first command.
PROBES = {
    "sideways": {"history": (0.0, 0.0, 0.0), "future": (0.0, 0.4, 0.0)},
    "stairs": {"history": (0.5, 0.0, 0.0), "future": (0.5, 0.0, 0.0)},
}
PROBE_T0 = 2 * COMMAND_HOLD_TICKS  # 1 s of history before the probe's window starts


def readable_by(platforms: tuple[str, ...], data_platform: str) -> tuple[str, ...]:
    """The platforms whose models read `data_platform`'s windows: those with its joint count (the
    proprioception holds the joints' readings, so a quadruped's model cannot read the wheeled robot's)."""
    joints = get_platform(data_platform).n_joints
    return tuple(p for p in platforms if get_platform(p).n_joints == joints)


def train_platforms(cfg: ScaleConfig, layout: Layout, stages: Stages, lr: float, progress: bool,
                    backend: str) -> dict[str, pathlib.Path]:
    """Every platform's collections and its run: {platform: run} (empty without platforms)."""
    pc, protocol = cfg.platform_awareness, cfg.protocol
    runs = {}
    for platform in pc.platforms:
        def gather(split, envs, seed):
            return collect(cfg, stages, "train", layout.data / f"platform_{platform}_{split}", envs, pc.seconds, seed,
                           backend, progress, platform=platform)

        train, val = gather("train", pc.envs, protocol.platform_training[0]), gather("val", pc.val_envs,
                                                                                    protocol.platform_validation[0])
        out = layout.runs / f"platform_{platform}"
        stages.run(f"train {out.name}", (out / SUMMARY).exists(), lambda out=out, train=train, val=val: train_main(
            TrainArgs(out=out, data=(train,), val=(val,), model="fdm", preset=preset(cfg), epochs=pc.epochs,
                      batch_size=pc.batch_size, lr=lr, seed=0, resume=out.exists(), progress=progress)))
        fit_threshold(stages, out, val)
        runs[platform] = out
    return runs


def probe_world(name: str, cfg: ScaleConfig):
    """(world, start x) of a probe: a plane, or the stairs course with the robots 1 s of walking before it."""
    if name == "stairs":
        world, _ = stairs_course(cfg.platform_awareness.stair_rise)
        return world, -0.5
    return build_world("plane", cfg.protocol.platform_test[0]), 0.0


def probe_windows(platform: str, name: str, cfg: ScaleConfig) -> dict[str, np.ndarray]:
    """The probe's windows of one platform: `probe_envs` robots side by side (0.5 m apart, headings spread
    over +-0.15 rad about +x), one window each at PROBE_T0, cut and sensed as collection cuts them."""
    n = cfg.platform_awareness.probe_envs
    world, x0 = probe_world(name, cfg)
    sim = Simulator(platform, world, backend="mujoco")
    y = 0.5 * (np.arange(n) - (n - 1) / 2)
    qpos, qvel = sim.standing(np.stack([np.full(n, x0), y], axis=-1), np.linspace(-0.15, 0.15, n))
    probe = PROBES[name]
    wcfg = window_config(windows_lib.WindowConfig.windows_per_env_s)
    ticks = PROBE_T0 + wcfg.horizon_ticks + 1

    def command(t):
        return np.tile(np.asarray(probe["history" if t < PROBE_T0 else "future"], np.float32), (n, 1))

    traj = sim.run(qpos, qvel, command, ticks)
    env, t0 = np.arange(n), np.full(n, PROBE_T0)
    windows = windows_lib.cut_windows(traj, env, t0, wcfg)
    sensed = windows_lib.sense_windows(world.grid(), traj["pos_world"][env, t0], traj["yaw"][env, t0])
    return {**windows, **sensed}


def _probe_summary(pose: np.ndarray, **failure: float) -> dict:
    """Final-step forward and lateral means over the robots of pose [n, F, 4] (heading frame at the window's
    start), their paths [n, F, 2], and the failure figure given."""
    return {"forward_m": float(pose[:, -1, 0].mean()), "lateral_m": float(pose[:, -1, 1].mean()),
            "paths": np.asarray(pose[:, :, :2]).round(3).tolist(), **failure}


def probe_results(models: dict, cfg: ScaleConfig) -> dict:
    """{probe: {platform: {"actual": {"lateral_m", "forward_m", "failed"}, "paths": [n, F, 2] m,
    "models": {model: {"lateral_m", "forward_m", "failure_prob", "paths"}}}}}: means over the probe's robots,
    final step, in each window's heading frame; failure_prob the mean over robots of the highest step
    probability; the models that read the platform's windows (`readable_by`)."""
    out = {}
    for name in PROBES:
        out[name] = {}
        for platform in cfg.platform_awareness.platforms:
            windows = probe_windows(platform, name, cfg)
            entry = {"actual": _probe_summary(windows["future_pose"],
                                              failed=float(windows["future_failure"][:, -1].mean())),
                     "models": {}}
            for model_name in readable_by(tuple(models), platform):
                pose, prob = (np.asarray(a) for a in models[model_name].predict(windows))
                entry["models"][model_name] = _probe_summary(pose, failure_prob=float(prob.max(axis=1).mean()))
            out[name][platform] = entry
    return out


def probes_figure(probes: dict, platforms: tuple[str, ...]):
    """Per probe (rows) and platform (columns): the robots' paths and its own model's predictions."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(3.6 * len(platforms), 3.4 * len(probes)), layout="constrained")
    axes = fig.subplots(len(probes), len(platforms), squeeze=False)
    for row, (name, per_platform) in enumerate(probes.items()):
        for col, platform in enumerate(platforms):
            ax, entry = axes[row][col], per_platform[platform]
            for k, path in enumerate(entry["actual"]["paths"]):
                path = np.asarray(path)
                ax.plot(path[:, 0], path[:, 1], color="black", lw=1, label="simulated" if k == 0 else None)
            for m, (model_name, pred) in enumerate(entry["models"].items()):
                style = {"color": f"C{m}", "lw": 1, "ls": "-" if model_name == platform else "--"}
                for k, path in enumerate(pred["paths"]):
                    path = np.asarray(path)
                    ax.plot(path[:, 0], path[:, 1], **style, label=f"{model_name}'s model" if k == 0 else None)
            ax.set_title(f"{name}: {platform}", fontsize="medium")
            ax.set_xlabel("forward (m, heading at the window's start)")
            ax.set_ylabel("left (m)")
            ax.set_aspect("equal", adjustable="datalim")
            ax.grid(alpha=0.3)
            if row == col == 0:
                ax.legend(fontsize="x-small")
    return fig


def score_platforms(cfg: ScaleConfig, layout: Layout, stages: Stages, runs: dict[str, pathlib.Path], backend: str,
                    progress: bool) -> dict:
    """The platforms' test sets (collected here, in the scoring stage), every model on each, and the probes:
    {"models": {platform: provenance}, "worlds": {world: {platform: {"windows", "methods", "paired"}}},
    "probes": `probe_results`}; REPORTING/platforms.json and the probes' figure beside the page."""
    pc = cfg.platform_awareness
    if not pc.platforms:
        return {}
    path = layout.reporting / RESULTS
    tests = {(platform, world): collect(cfg, stages, world, layout.reporting / f"test_platform_{platform}_{world}",
                                        pc.test_envs, pc.seconds, seed, backend, progress, platform=platform)
             for platform in pc.platforms for world, seed in zip(TEST_WORLDS, cfg.protocol.platform_test)}

    def score():
        models = {platform: load_model(run) for platform, run in runs.items()}
        thresholds = {platform: read_failure_threshold(run) for platform, run in runs.items()}
        worlds = {}
        for world in TEST_WORLDS:
            worlds[world] = {}
            for platform in pc.platforms:
                windows = open_dataset(tests[platform, world])
                readers = readable_by(pc.platforms, platform)
                results = predict_world({**{q: models[q] for q in readers}, "const_vel": ConstantVelocityModel()},
                                        windows, EvalConfig().batch_size, desc=f"{world} {platform}")
                pairs = [(platform, other) for other in [*readers, "const_vel"] if other != platform]
                worlds[world][platform] = {"windows": len(windows), "methods": world_metrics(results, thresholds),
                                           "paired": paired_metrics(results, pairs)}
        probes = probe_results(models, cfg)
        write_bytes_atomic(layout.out / FIGURE, png_bytes(probes_figure(probes, pc.platforms)))
        write_json_atomic(path, {"models": {p: {**checkpoint_provenance(run), "run": run.name,
                                                "failure_threshold": thresholds[p]} for p, run in runs.items()},
                                 "worlds": worlds, "probes": probes})

    stages.run("score platforms", path.exists(), score)
    return json.loads(path.read_text())


def score_platform_navigation(cfg: ScaleConfig, layout: Layout, stages: Stages, runs: dict[str, pathlib.Path],
                              backend: str) -> dict:
    """Every platform's robot planning towards the goals of the nav3d reporting tile sets with its own model
    and the paper's settings: {"world", "settings", "rows": {platform: `pooled.summarize`}, "paired":
    {"P_vs_Q": `pooled.paired_difference`}} (the same tiles for every robot); REPORTING/platform_navigation.json."""
    if not runs:
        return {}
    path = layout.reporting / NAVIGATION
    dirs = [layout.reporting / "navigation_platforms" / f"seed_{seed}" for seed in cfg.protocol.reporting_tiles]

    def score():
        for seed, out in zip(cfg.protocol.reporting_tiles, dirs):
            for platform, run in runs.items():
                navigate_row(cfg, out, NAVIGATION_WORLD, "fdm", run, PAPER_SETTINGS, seed, backend,
                             f"platform_{platform}", cfg.navigation.timeout_s)
        rows = pooled_rows(dirs, NAVIGATION_WORLD, [f"platform_{p}" for p in runs])
        by_platform = {p: rows[f"platform_{p}"] for p in runs}
        write_json_atomic(path, {
            "world": NAVIGATION_WORLD, "settings": PAPER_SETTINGS.name,
            "rows": {p: summarize(e) for p, e in by_platform.items()},
            "paired": {f"{a}_vs_{b}": paired_difference(by_platform[a], by_platform[b], a, b)
                       for a, b in itertools.combinations(runs, 2)}})

    stages.run("score platform navigation", path.exists(), score)
    return json.loads(path.read_text())
