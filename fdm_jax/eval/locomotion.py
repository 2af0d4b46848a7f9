"""How well a platform walks, measured through the collection path: the locomotion page's figures.

Every figure runs `Simulator` (MuJoCo C) with the platform's own controller, so the scripted trot and a
learned policy (`fdm_jax.robots.platforms.learned_platform`) are measured the same way, at the same seeds:
- flat ground: robots x seconds of the collection's command sampler on a plane, respawning after a
  failure; the falls (episodes ending in a failure label) and constant velocity's final (5 s) error on
  the non-failing windows cut from the same rollouts, as collection cuts them;
- stairs: straight walks at 0.5 m/s over a flight up, a landing and the flight down, for each riser
  height; a crossing ends past the far end without a failure label;
- failing windows: the share of the windows collection cuts from random-command rollouts of the 2d, 2d3d
  and 3d test worlds that end in a failure, per env slot (the same spawns and commands for every platform,
  so two platforms are compared env by env);
- the predictability floor of the 3d world (`fdm_jax.eval.floor`: twins sharing the full state at each
  window's start, one pushed by 1e-3 m/s), the twins' mean final distance, per env slot;
- the oracle on nav3d (`fdm_jax.plan.oracle`: MPPI over the simulator itself): what share of the
  planning tiles (stairs of 0.15-0.40 m, ramps of 15-45 deg) the robot reaches, fails on or times out on
  when the planner knows exactly what it will do; a time-out is a tile the robot cannot cross, so no
  model of it could plan there.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from fdm_jax.data import windows as W
from fdm_jax.data.collect import window_config
from fdm_jax.data.commands import random_command_rollout
from fdm_jax.eval.floor import FloorConfig, simulate_twin_windows
from fdm_jax.geometry import integrate_velocities
from fdm_jax.models.integrate import PREDICTION_DT_S
from fdm_jax.plan.episodes import BenchmarkConfig
from fdm_jax.plan.navigate import NavigateArgs, setup_benchmark
from fdm_jax.sim.env import CONTROL_DT, frozen
from fdm_jax.sim.rollout import Simulator
from fdm_jax.stats import bootstrap_interval
from fdm_jax.terrain import build_world
from fdm_jax.terrain.grid import World

# Courses: 13 m x 8 m at 2.5 cm (stair edges stay sharp), the obstacle across the whole width; the env ends
# 1.5 m before the world's edge, so the robots walk along the middle.
COURSE_RES = 0.025
COURSE_X0, COURSE_NX, COURSE_NY = -3.0, 521, 321


def _course(profile: np.ndarray) -> World:
    return World.from_heights(np.tile(profile, (COURSE_NY, 1)), COURSE_RES,
                              origin=(COURSE_X0, -(COURSE_NY - 1) * COURSE_RES / 2))


def course_x() -> np.ndarray:
    """[COURSE_NX] the x of every course column, m."""
    return COURSE_X0 + COURSE_RES * np.arange(COURSE_NX)


def stairs_course(rise=0.15, tread=0.3, steps=5, start=1.0, landing=1.2) -> tuple[World, float]:
    """A flight of ``steps`` risers up, a landing, the same flight down; returns (world, far end x)."""
    x, h = course_x(), np.zeros(COURSE_NX)
    down = start + steps * tread + landing
    for i in range(steps):
        h[x >= start + i * tread] = rise * (i + 1)
    for i in range(steps):
        h[x >= down + i * tread] = rise * (steps - 1 - i)
    return _course(h), down + steps * tread


def ramp_course(degrees=20.0, start=1.0, length=1.5, landing=1.2) -> tuple[World, float]:
    x, slope = course_x(), np.tan(np.radians(degrees))
    top = slope * length
    down = start + length + landing
    h = np.minimum(np.clip((x - start) * slope, 0, top), np.clip(top - (x - down) * slope, 0, top))
    return _course(h), down + length


def step_course(height=0.4, start=1.0, length=1.5) -> tuple[World, float]:
    x = course_x()
    return _course(np.where((x >= start) & (x < start + length), height, 0.0)), start + length


def crossings(platform, world: World, far_end: float, tries: int = 10, seed: int = 0, vx: float = 0.5) -> int:
    """Walks straight over the course past ``far_end`` without a failure label, out of ``tries`` from
    starts jittered by ``seed`` (x -0.4..-0.2 m, y +-0.2 m, yaw +-0.1 rad)."""
    rng = np.random.default_rng(seed)
    starts = np.array([(rng.uniform(-0.4, -0.2), rng.uniform(-0.2, 0.2), rng.uniform(-0.1, 0.1))
                       for _ in range(tries)])
    sim = Simulator(platform, world, backend="mujoco")
    qpos, qvel = sim.standing(starts[:, :2], starts[:, 2])
    command = np.tile(np.array([vx, 0.0, 0.0], np.float32), (tries, 1))
    seconds = (far_end + 1.0) / vx + 5.0
    records = sim.run(qpos, qvel, lambda _: command, int(round(seconds / CONTROL_DT)))
    passed = records["pos_world"][:, -1, 0] > far_end + 0.3
    return int((passed & ~records["failed"][:, -1] & records["valid"][:, -1]).sum())


def episode_ends_failed(traj: dict[str, np.ndarray]) -> int:
    """Episodes of a respawning rollout that ended in a failure label."""
    last = np.ones(traj["failed"].shape, bool)
    last[:, :-1] = traj["episode"][:, 1:] != traj["episode"][:, :-1]
    return int((last & traj["failed"]).sum())


def rollout_windows(traj: dict[str, np.ndarray]) -> tuple[dict[str, np.ndarray], np.ndarray, np.ndarray]:
    """Every window of a rollout, cut as collection cuts them: (windows, env [M], t0 [M])."""
    cfg = window_config(W.WindowConfig.windows_per_env_s)
    env, t0 = np.nonzero(W.eligible_starts(traj["failed"], traj["valid"], W.episodes_of(traj), cfg))
    return W.cut_windows(traj, env, t0, cfg), env, t0


def plane_windows(traj: dict[str, np.ndarray]) -> tuple[dict[str, np.ndarray], np.ndarray, np.ndarray]:
    """The non-failing windows of a rollout (`rollout_windows`): (windows, env [M], t0 [M])."""
    windows, env, t0 = rollout_windows(traj)
    ok = ~windows["future_failure"][:, -1]
    return {k: v[ok] for k, v in windows.items()}, env[ok], t0[ok]


def final_errors(twists: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """[M, F, 3] per-step twists (vx, vy, yaw rate) integrated -> [M] final position error (m) against
    truth [M, F, 4] (x, y, sin, cos)."""
    pose = np.asarray(integrate_velocities(jnp.asarray(twists), PREDICTION_DT_S))
    return np.linalg.norm(pose[:, -1, :2] - truth[:, -1, :2], axis=-1)


@dataclasses.dataclass(frozen=True)
class LocomotionEvalConfig:
    """seeds: one plane world, spawn, command and stair-jitter draw per seed (none is a seed of training
    or of the results' protocol). rises: riser heights of the stairs courses (m)."""

    seeds: tuple[int, ...] = (7000, 7001, 7002)
    flat_envs: int = 64
    flat_seconds: float = 60.0
    rises: tuple[float, ...] = (0.15, 0.20, 0.25)
    stair_tries: int = 10
    failing_worlds: tuple[str, ...] = ("2d", "2d3d", "3d")
    test_envs: int = 64
    test_seconds: float = 20.0
    floor_envs: int = 64
    nav_tiles: int = 16
    oracle_path_weight: float = 1.0  # the per-step goal term, the pipeline's setting for the oracle


def flat_ground(platform, seed: int, cfg: LocomotionEvalConfig) -> dict:
    """Falls, constant velocity's 5 s error on the non-failing windows and the mean joint effort per tick
    (`TickRecord.energy`, over the ticks of envs still walking) of one plane rollout."""
    world = build_world("plane", seed)
    sim = Simulator(platform, world, "mujoco")
    traj = random_command_rollout(sim.platform, world, "mujoco", jax.random.key(seed), cfg.flat_envs,
                                  cfg.flat_seconds, simulator=sim)
    windows, _, _ = plane_windows(traj)
    error = final_errors(windows["commands"], windows["future_pose"])
    walking = ~frozen(traj["failed"], traj["valid"])
    return {"falls": episode_ends_failed(traj), "windows": int(len(error)),
            "const_vel_final_error_m": float(error.mean()), "energy_per_tick": float(traj["energy"][walking].mean())}


def failing_windows(platform, world_name: str, seed: int, cfg: LocomotionEvalConfig) -> dict:
    """[envs] windows and failing windows (a failure by the horizon's end) per env slot of one test world's
    random-command rollout."""
    world = build_world(world_name, seed)
    traj = random_command_rollout(platform, world, "mujoco", jax.random.key(seed), cfg.test_envs, cfg.test_seconds)
    windows, env, _ = rollout_windows(traj)
    failing = windows["future_failure"][:, -1]
    return {"windows": np.bincount(env, minlength=cfg.test_envs).tolist(),
            "failing": np.bincount(env[failing], minlength=cfg.test_envs).tolist()}


def floor_3d(platform, seed: int, cfg: LocomotionEvalConfig) -> dict:
    """[envs] windows and the sum of their twins' final distances (m) per env slot of the 3d world's floor."""
    sim = Simulator(platform, build_world("3d", seed), "mujoco")
    floor = simulate_twin_windows(sim, FloorConfig(envs=cfg.floor_envs), seed)
    return {"windows": np.bincount(floor.env_id, minlength=cfg.floor_envs).tolist(),
            "distance_m": np.bincount(floor.env_id, floor.twin_distance, minlength=cfg.floor_envs).tolist()}


def oracle_nav3d(platform, seed: int, cfg: LocomotionEvalConfig) -> dict:
    """Per tile of the nav3d tile set `seed`: its kind and size (stairs: riser m; ramp: deg) and whether the
    oracle's episode succeeded, failed or timed out."""
    args = NavigateArgs(world="nav3d", planner="oracle", out=None, episodes=cfg.nav_tiles,
                        batch_envs=cfg.nav_tiles, backend="mujoco", seed=seed, path_weight=cfg.oracle_path_weight)
    bench = setup_benchmark(args, BenchmarkConfig(), platform=platform)
    results, _ = bench.run(bench.loop("oracle"), "oracle", 0, cfg.nav_tiles, BenchmarkConfig())
    return {"kind": list(bench.tiles.kind[:cfg.nav_tiles]),
            "param": [round(float(p), 3) for p in bench.tiles.param[:cfg.nav_tiles]],
            "success": results.success.astype(int).tolist(), "failed": results.failed.astype(int).tolist(),
            "timed_out": (~results.success & ~results.failed).astype(int).tolist()}


def _per_env(per_seed: dict, key: str, seeds) -> np.ndarray:
    """The per-env-slot counts of every seed, seed after seed: [seeds x envs]."""
    return np.concatenate([np.asarray(per_seed[str(s)][key], np.float64) for s in seeds])


def ratio_of_sums(a: np.ndarray, b: np.ndarray) -> float | None:
    return float(a.sum() / b.sum()) if b.sum() > 0 else None


def paired_env_interval(numerator: tuple[np.ndarray, np.ndarray], denominator: tuple[np.ndarray, np.ndarray],
                        combine) -> list[float] | None:
    """95 % bootstrap interval of combine(ratio A, ratio B), ratio X = sum(numerator X) / sum(denominator X)
    over the same resampled env slots for A and B (the slots share spawns and commands)."""
    def statistic(i):
        a, b = ratio_of_sums(numerator[0][i], denominator[0][i]), ratio_of_sums(numerator[1][i], denominator[1][i])
        return None if a is None or b is None else combine(a, b)
    return bootstrap_interval(len(numerator[0]), statistic)


def evaluate_platform(platform, cfg: LocomotionEvalConfig = LocomotionEvalConfig()) -> dict:
    """Every figure of the module docstring, per seed and summed or averaged over seeds."""
    flat = {str(seed): flat_ground(platform, seed, cfg) for seed in cfg.seeds}
    failing = {world: {str(seed): failing_windows(platform, world, seed, cfg) for seed in cfg.seeds}
               for world in cfg.failing_worlds}
    floor = {str(seed): floor_3d(platform, seed, cfg) for seed in cfg.seeds}
    oracle = {str(seed): oracle_nav3d(platform, seed, cfg) for seed in cfg.seeds}
    stairs = {}
    for rise in cfg.rises:
        world, far_end = stairs_course(rise)
        stairs[f"{rise:.2f}"] = {str(seed): crossings(platform, world, far_end, cfg.stair_tries, seed)
                                 for seed in cfg.seeds}
    windows = sum(f["windows"] for f in flat.values())
    return {
        "flat_ground": flat,
        "falls": sum(f["falls"] for f in flat.values()),
        "const_vel_final_error_m": sum(f["const_vel_final_error_m"] * f["windows"] for f in flat.values()) / windows,
        "stairs": stairs,
        "stairs_tries_per_seed": cfg.stair_tries,
        "failing_windows": failing,
        "floor_3d": floor,
        "oracle_nav3d": oracle,
    }


def baseline_of(results: dict, name: str) -> str | None:
    """The scripted gait a learned entry of results.json is paired with (its policy's `baseline`); None for
    a scripted entry."""
    policy = results.get("policies", {}).get(name)
    return None if policy is None else policy["baseline"]


def render_page(results: dict) -> str:
    """The locomotion page (markdown) from `experiments/locomotion.py`'s results.json alone: the scripted
    gaits first, then the learned policies, each paired with its own scripted gait."""
    cfg, platforms = results["config"], results["platforms"]
    # JSON sorts its keys: the scripted gaits first, the trot leading.
    names = sorted(platforms, key=lambda n: (baseline_of(results, n) is not None, n != "quadruped_scripted", n))
    seeds = ", ".join(str(s) for s in cfg["seeds"])
    lines = ["# Locomotion: the scripted trot and learned policies, measured through the collection path", "",
             f"Seeds {seeds}; every figure from `Simulator` on MuJoCo C with the platform's own controller "
             "(`fdm_jax/eval/locomotion.py`).", ""]
    for name in names:
        policy, parts = results.get("policies", {}).get(name), []
        if policy is not None:
            parts.append(f"brax PPO residual over `{baseline_of(results, name)}`, {policy['total_steps']:,} env "
                         f"steps, trained at commit {policy['commit']} "
                         f"(`{policy['path']}`)")
        if "measured_at" in platforms[name]:
            parts.append(f"measured at commit {platforms[name]['measured_at']}")
        lines.append(f"- `{name}`" + (": " + "; ".join(parts) if parts else "") + ".")
    lines += ["", "| figure | " + " | ".join(f"`{n}`" for n in names) + " | goal |",
              "|---|" + "---|" * len(names) + "---|"]
    envs, seconds = cfg["flat_envs"], cfg["flat_seconds"]
    per_seed = lambda n, key: " / ".join(str(platforms[n]["flat_ground"][str(s)][key]) for s in cfg["seeds"])
    lines.append(f"| falls on flat ground, {envs} robots x {seconds:g} s of the collection's commands, per seed | "
                 + " | ".join(per_seed(n, "falls") for n in names) + " | 0 at each seed |")
    lines.append("| constant velocity's final (5 s) error on the plane's non-failing windows (m) | "
                 + " | ".join(f"{platforms[n]['const_vel_final_error_m']:.2f}" for n in names) + " | <= 0.35 |")
    tries = cfg["stair_tries"]
    for rise in cfg["rises"]:
        key = f"{rise:.2f}"
        cells = [" / ".join(str(platforms[n]["stairs"][key][str(s)]) for s in cfg["seeds"]) for n in names]
        goal = f"{3 * tries - 1} of {3 * tries}" if abs(rise - 0.15) < 1e-9 else "stated"
        lines.append(f"| {rise:.2f} m stairs crossed at 0.5 m/s, of {tries} per seed | " + " | ".join(cells)
                     + f" | {goal} |")
    lines.append(f"| highest riser crossed at least {HIGHEST_RISER_SHARE:.0%} of the time at every seed (m) | "
                 + " | ".join(_highest_riser(platforms[n]["stairs"], cfg) for n in names) + " | stated |")
    lines += _failing_and_floor_rows(cfg, platforms, names, {n: baseline_of(results, n) for n in names})
    command = ["python experiments/locomotion.py --out experiments/results/locomotion"]
    paths = [meta["path"] for meta in results.get("policies", {}).values()]
    if paths:  # one --policy with every path: tyro keeps only the last of repeated flags
        command.append("--policy " + " ".join(paths))
    lines += ["", f"Regenerate: `{' '.join(command)}`.", ""]
    return "\n".join(lines)


# The learned-locomotion issue's "highest riser climbed 9 of 10 times": at every seed, not in sum.
HIGHEST_RISER_SHARE = 0.9


def _highest_riser(stairs: dict, cfg: dict) -> str:
    """The highest of the page's risers crossed at least HIGHEST_RISER_SHARE of the tries at every seed
    ("none" if not even the lowest is)."""
    crossed = [rise for rise in cfg["rises"] if all(stairs[f"{rise:.2f}"][str(s)] >= HIGHEST_RISER_SHARE * cfg["stair_tries"]
                                                 for s in cfg["seeds"])]
    return f"{max(crossed):.2f}" if crossed else "none"


def _failing_and_floor_rows(cfg: dict, platforms: dict, names: list[str], baselines: dict) -> list[str]:
    """Rows of the failing share per test world and of the 3d floor, each learned policy with a paired
    interval over env slots against its scripted gait (`baselines`: name -> that gait, None for a gait)."""
    seeds, against = cfg["seeds"], "its scripted gait"
    envs = f"{cfg['test_envs']} robots x {cfg['test_seconds']:g} s per seed"
    rows = []

    def cells(series, combine, unit):
        out = []
        for name in names:
            num, den = series(name)
            if baselines[name] is None:
                out.append(f"{ratio_of_sums(num, den):.{unit}f}")
                continue
            num0, den0 = series(baselines[name])
            value, ci = combine(ratio_of_sums(num, den), ratio_of_sums(num0, den0)), \
                paired_env_interval((num, num0), (den, den0), combine)
            interval = "no interval" if ci is None else f"[{ci[0]:+.{unit}f}, {ci[1]:+.{unit}f}]"
            out.append(f"{ratio_of_sums(num, den):.{unit}f} ({value:+.{unit}f} {interval})")
        return out

    difference = lambda a, b: a - b
    for world in cfg["failing_worlds"]:
        series = lambda n, w=world: (_per_env(platforms[n]["failing_windows"][w], "failing", seeds),
                                     _per_env(platforms[n]["failing_windows"][w], "windows", seeds))
        rows.append(f"| share of the {world} world's windows that end in a failure ({envs}; a policy's "
                    f"difference from {against}, paired over env slots) | " + " | ".join(cells(series, difference, 2))
                    + " | side by side |")
    series = lambda n: (_per_env(platforms[n]["floor_3d"], "distance_m", seeds),
                        _per_env(platforms[n]["floor_3d"], "windows", seeds))
    rows.append(f"| predictability floor, 3d: twins' mean final distance after 5 s (m; {cfg['floor_envs']} robots per "
                f"seed; a policy's ratio to {against} - 1, paired over env slots) | "
                + " | ".join(cells(series, lambda a, b: a / b - 1.0, 2)) + " | at most half the trot's |")
    tiles = f"{cfg['nav_tiles']} tiles per seed"
    rows.append(f"| the oracle on nav3d: tiles reached / failed on / timed out on ({tiles}, summed) | "
                + " | ".join("{} / {} / {}".format(*_oracle_counts(platforms[n]["oracle_nav3d"], seeds)) for n in names)
                + " | time-outs below 5 % |")
    series = lambda n: (_per_env(platforms[n]["oracle_nav3d"], "timed_out", seeds),
                        np.ones(len(seeds) * cfg["nav_tiles"]))
    rows.append(f"| share of nav3d tiles the oracle times out on ({tiles}; a policy's difference from {against}, "
                "paired over tiles) | " + " | ".join(cells(series, difference, 2)) + " | below 0.05 |")
    return rows


def _oracle_counts(per_seed: dict, seeds) -> tuple[int, int, int]:
    """(reached, failed on, timed out on) over the tiles of every seed."""
    return tuple(int(sum(sum(per_seed[str(s)][key]) for s in seeds)) for key in ("success", "failed", "timed_out"))
