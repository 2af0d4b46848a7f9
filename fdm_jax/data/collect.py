"""`python -m fdm_jax collect`: simulate envs on a world, store trajectories and training windows.

Envs run in batches; each finished batch is written (trajectories, then its windows) and recorded in
progress.json, so memory stays at one batch and an interrupted run resumes with `--resume`, which
skips the recorded batches and regenerates exactly the same data for the rest (batch b draws from
seed-and-b streams only). metadata.json is written last and marks the collection complete.

The same streams split a collection across processes or hosts: `--part K --parts N` collects batches K,
K + N, K + 2N, ... into OUT/part_K, and `open_dataset(OUT)` reads the N parts as the one collection they
make up, window for window. On an accelerator, `--devices N` splits each batch's envs over N devices instead
(MJX), with the same records.
"""

from __future__ import annotations

import dataclasses
import functools
import importlib.metadata
import math
import pathlib
import shutil
import time
from typing import Callable, Literal

import jax
import numpy as np
import tqdm

from fdm_jax import parallel
from fdm_jax.data import commands as commands_lib
from fdm_jax.data import storage
from fdm_jax.data import windows as windows_lib
from fdm_jax.io import OutDir, write_json_atomic
from fdm_jax.robots import PLATFORM_NAMES
from fdm_jax.sim import env as env_lib
from fdm_jax.sim import rollout
from fdm_jax.sim import reality as reality_lib
from fdm_jax.sim.backends import BACKEND_NAMES, resolve_backend
from fdm_jax.sim.reality import REALITY_NAMES
from fdm_jax.terrain import WORLD_NAMES, build_world
from fdm_jax.terrain.grid import World

# Trajectory chunks hold at most this many envs (one env's record is ~0.3 MB a second of simulation);
# the chunk size divides the batch size, so each batch writes whole chunks.
MAX_CHUNK_ENVS = 64
VERSIONED_PACKAGES = ("fdm_jax", "jax", "mujoco", "mujoco-mjx", "numpy", "zarr")
# progress.json / metadata.json counters (`windows.episode_counts`).
EPISODE_COUNTS = ("episodes", "failed_episodes", "ended_episodes", "unstable_episodes")

# simulate(platform, world, backend, key, n_envs, seconds, progress=callback(ticks_done)) -> records,
# the dict of [N, T, ...] arrays of `Simulator.run`
SimulateFn = Callable[..., dict]


@dataclasses.dataclass(frozen=True)
class CollectPreset:
    """Sizes a preset fills in where the command line leaves them out."""

    envs: int
    seconds: float
    batch_envs: int


PRESETS = {
    # Minutes on a 2-core CPU.
    "demo": CollectPreset(envs=128, seconds=20.0, batch_envs=128),
    # docs/reference.md: 80k samples per round from 10k parallel envs (about 8 random windows per env here).
    "paper": CollectPreset(envs=10_000, seconds=20.0, batch_envs=2048),
}


@dataclasses.dataclass(frozen=True)
class CollectArgs:
    """Simulate envs on a world and store their trajectories and training windows under --out."""

    platform: Literal[PLATFORM_NAMES]
    """Robot platform."""
    world: Literal[WORLD_NAMES]
    """World to collect in; built from --seed."""
    out: OutDir
    """Collection directory; refused if it exists, unless --overwrite or --resume."""
    envs: int | None = None
    """Envs in all, at least 1 (default: from --preset)."""
    seconds: float | None = None
    """Simulated seconds per env, at least 5.5: one window, a 0.5 s history and 5 s ahead (default: from
    --preset)."""
    backend: Literal[BACKEND_NAMES] = "auto"
    """Physics backend; auto: mjx on an accelerator, mujoco on a CPU."""
    seed: int = 0
    """Seeds the world, spawns, commands and window selection."""
    batch_envs: int | None = None
    """Envs simulated (and held in memory) at once, at least 1 (default: from --preset)."""
    windows_per_env_s: float = windows_lib.WindowConfig.windows_per_env_s
    """Random windows drawn per simulated env-second, >= 0 (pre-failure windows come on top)."""
    preset: Literal["demo", "paper"] = "demo"
    """Sizes for the fields left out: demo (minutes on a 2-core CPU) or paper (10k envs)."""
    overwrite: bool = False
    """Delete an existing collection at --out first."""
    resume: bool = False
    """Continue the interrupted collection at --out (same arguments; an --out that does not exist is
    refused)."""
    planner_share: float = 0.0
    """Share of envs (0 to 1) driven by the MPPI planner towards random goals instead of random commands."""
    planner_run: pathlib.Path | None = None
    """Training run whose model the planner uses (needed when --planner-share > 0)."""
    planner_population: int = 128
    """Candidates per planning call of planner-driven envs, one MPPI iteration; at least 4, more than the
    reward's 3 risk neighbours (the benchmark plans with 512 x 2: data needs plausible plans towards goals,
    at a quarter of the cost or less)."""
    planner_explore: float = 0.0
    """Probability (0 to 1) that a planner-driven env executes a random candidate of its planning call
    instead of the plan (`MPPIConfig.explore`): the candidates its model rates risky get labelled too."""
    devices: int = 1
    """Devices each batch's envs are split over (MJX only; --envs and --batch-envs multiples of it), with the
    same data as on one device; on a CPU, XLA_FLAGS=--xla_force_host_platform_device_count=N makes N."""
    parts: int = 1
    """Parts the collection is split into, collected by separate runs (processes or hosts), at least 1."""
    part: int = 0
    """The part this run collects, 0 to --parts - 1, into OUT/part_K (batches K, K + parts, ...); read the
    whole with open_dataset(OUT) once every part is done."""
    respawn: bool = True
    """Restart an env that failed or left the world at a new spawn point (a new episode in its slot);
    --no-respawn keeps it frozen to the end of its batch."""
    reality: tuple[Literal[REALITY_NAMES], ...] = ()
    """Reality families the training simulator lacks, composable (`fdm_jax.sim.reality`): a "real" dataset."""
    safe_only: bool = False
    """Keep only windows without a failure, as logged robot data holds (for a "real" dataset)."""
    progress: bool = True
    """Show a progress bar (sim-seconds and windows)."""


def _choose(name: str, value: str, valid) -> None:
    if value not in valid:
        raise ValueError(f"unknown {name} {value!r}; valid {name}s: {', '.join(valid)}")


def resolve_args(args: CollectArgs) -> CollectArgs:
    """Checks every argument and fills preset sizes; raises ValueError naming the bad field.

    The backend is resolved ('auto' -> mjx or mujoco) so that the metadata names what really ran.
    """
    _choose("platform", args.platform, PLATFORM_NAMES)
    _choose("world", args.world, WORLD_NAMES)
    _choose("preset", args.preset, tuple(PRESETS))
    if args.overwrite and args.resume:
        raise ValueError("--overwrite and --resume exclude each other: pick one")
    preset = PRESETS[args.preset]
    envs = preset.envs if args.envs is None else args.envs
    seconds = preset.seconds if args.seconds is None else args.seconds
    batch_envs = preset.batch_envs if args.batch_envs is None else args.batch_envs
    for name, value in (("envs", envs), ("seconds", seconds), ("batch_envs", batch_envs)):
        if not 0 < value < float("inf"):
            raise ValueError(f"--{name.replace('_', '-')} must be positive and finite, got {value}")
    if args.planner_population < 4:  # the planner's reward ranks each candidate against 3 risk neighbours
        raise ValueError(f"--planner-population must be at least 4 (more than the reward's 3 risk neighbours), "
                         f"got {args.planner_population}")
    if not 0.0 <= args.planner_share <= 1.0:
        raise ValueError(f"--planner-share must be in [0, 1], got {args.planner_share}")
    if not 0.0 <= args.planner_explore <= 1.0:
        raise ValueError(f"--planner-explore must be a probability in [0, 1], got {args.planner_explore}")
    if args.planner_share > 0 and args.planner_run is None:
        raise ValueError("--planner-share > 0 needs --planner-run RUN_DIR (the model the planner plans with)")
    if not 0 <= args.windows_per_env_s < float("inf"):
        raise ValueError(f"--windows-per-env-s must be >= 0, got {args.windows_per_env_s}")
    if args.parts < 1 or not 0 <= args.part < args.parts:
        raise ValueError(f"--part {args.part} of --parts {args.parts}: give --parts >= 1 and 0 <= --part < --parts")
    n_batches = len(part_batches(int(envs), int(min(batch_envs, envs))))
    if args.parts > n_batches:
        raise ValueError(f"--parts {args.parts} exceeds the collection's {n_batches} batches of --batch-envs "
                         f"{int(min(batch_envs, envs))}: lower --parts or --batch-envs")
    if args.devices < 1:
        raise ValueError(f"--devices must be at least 1, got {args.devices}")
    if args.devices > 1:
        if resolve_backend(args.backend) != "mjx":
            raise ValueError(f"--devices {args.devices} splits envs over devices with MJX: add --backend mjx (MuJoCo "
                             "C steps on the host; split its collections with --part/--parts)")
        if args.planner_share > 0:
            raise ValueError("--devices > 1 splits random-command batches; planner-driven ones (--planner-share > 0) "
                             "run on one device: split them with --part/--parts")
        for name, value in (("envs", envs), ("batch_envs", min(batch_envs, envs))):
            if int(value) % args.devices:
                raise ValueError(f"--{name.replace('_', '-')} {int(value)} does not split over --devices "
                                 f"{args.devices}: make it a multiple of {args.devices}")
    cfg = window_config(args.windows_per_env_s)
    if n_records(seconds, cfg) < cfg.min_records:
        raise ValueError(
            f"--seconds {seconds} is too short for one window: it needs at least "
            f"{(cfg.min_records - 1) * cfg.dt:.2f} s (the first window starts at {cfg.first_start * cfg.dt:g} s, "
            f"after a full history, and looks {cfg.horizon_ticks * cfg.dt:g} s ahead)")
    out = pathlib.Path(args.out)
    if args.parts > 1:
        if (out / storage.METADATA_NAME).exists() or (out / storage.PROGRESS_NAME).exists():
            raise FileExistsError(f"{out} holds a collection of its own; give the parts an --out of their own")
        out = part_dir(out, args.part)
    return dataclasses.replace(args, out=out, envs=int(envs), seconds=float(seconds),
                               batch_envs=int(min(batch_envs, envs)), backend=resolve_backend(args.backend))


def part_dir(out: pathlib.Path, part: int) -> pathlib.Path:
    """Where part `part` of a collection split into parts under `out` is written."""
    return pathlib.Path(out) / f"{storage.PART_PREFIX}{part}"


def part_batches(envs: int, batch_envs: int, part: int = 0, parts: int = 1) -> range:
    """The batches (of `batch_envs` envs, the last maybe fewer) that part `part` of `parts` of a collection
    of `envs` envs collects: part, part + parts, ..."""
    return range(part, -(-envs // batch_envs), parts)


def window_config(windows_per_env_s: float) -> windows_lib.WindowConfig:
    """Windows cut on the simulator's tick and command hold."""
    return windows_lib.WindowConfig(dt=env_lib.CONTROL_DT, future_stride=rollout.COMMAND_HOLD_TICKS,
                                    windows_per_env_s=windows_per_env_s)


def n_records(seconds: float, cfg: windows_lib.WindowConfig) -> int:
    """Records per env: one per control tick plus the state before the first."""
    return int(round(seconds / cfg.dt)) + 1


def run_identity(args: CollectArgs) -> dict:
    """The arguments that determine the data (a resumed run must match them); the devices do not."""
    identity = {k: v for k, v in dataclasses.asdict(args).items()
                if k not in ("out", "overwrite", "resume", "progress", "devices")}
    return {**identity, "planner_run": None if args.planner_run is None else str(args.planner_run),
            "reality": list(args.reality)}  # as JSON reads it back


def check_out_dir(args: CollectArgs) -> dict | None:
    """Decides what to do with --out before any work: returns the progress to resume from, or None
    for a fresh start. Raises if the directory is in the way."""
    out = args.out
    if args.resume and not out.exists():
        raise FileNotFoundError(f"--resume: there is no collection at {out} to continue; leave out --resume "
                                "to start it")
    occupied = out.exists() and (not out.is_dir() or any(out.iterdir()))
    if not occupied:
        return None
    if args.resume:
        if not (out / storage.PROGRESS_NAME).exists():
            raise ValueError(f"--resume: {out} holds no collection progress ({storage.PROGRESS_NAME}); "
                             "use --overwrite to start again")
        if not (out / storage.STORE_NAME).exists():
            raise ValueError(f"--resume: {out} holds progress but no store ({storage.STORE_NAME}), so there is "
                             "nothing to continue; use --overwrite to start again")
        progress = storage.read_json(out / storage.PROGRESS_NAME)
        recorded, wanted = progress["run"], run_identity(args)
        differ = {k: (recorded.get(k), v) for k, v in wanted.items() if recorded.get(k) != v}
        if differ:
            detail = ", ".join(f"{k}: stored {a!r}, given {b!r}" for k, (a, b) in differ.items())
            raise ValueError(f"--resume: the arguments differ from the interrupted run ({detail})")
        return progress
    if not args.overwrite:
        raise FileExistsError(f"{out} exists; pass --overwrite to replace it or --resume to continue it")
    if not storage.is_collection(out):
        raise FileExistsError(f"{out} exists and is not a fdm_jax collection; refusing to delete it")
    return None


def package_versions() -> dict[str, str]:
    return {name: importlib.metadata.version(name) for name in VERSIONED_PACKAGES}


def random_rollout(simulator: rollout.Simulator, respawn: bool = True) -> SimulateFn:
    """Random time-correlated commands on one Simulator (compiled once, shared by all batches)."""
    return functools.partial(commands_lib.random_command_rollout, simulator=simulator, respawn=respawn)


def random_rollout_for(args: CollectArgs, world: World) -> SimulateFn:
    """collect_main's default rollout: random commands only. Planner-driven collection (--planner-share > 0)
    is composed above this layer, which knows no planner: `fdm_jax.plan.driven.collection_rollout`."""
    if args.planner_share > 0:
        raise ValueError("--planner-share > 0 needs a planner-driven rollout: run `python -m fdm_jax collect` "
                         "or pass rollout_for=fdm_jax.plan.driven.collection_rollout")
    return random_rollout(simulator_for(args, world), args.respawn)


def simulator_for(args: CollectArgs, world: World) -> rollout.Simulator:
    """The Simulator every batch of a collection runs on (its envs split over --devices)."""
    mesh = parallel.device_mesh(args.devices) if args.devices > 1 else None
    return rollout.Simulator(args.platform, world, args.backend, reality=args.reality, mesh=mesh)


def batch_windows(traj: dict[str, np.ndarray], world: World, env_start: int, rng: np.random.Generator,
                  cfg: windows_lib.WindowConfig, sensing: windows_lib.SensingConfig, reality: tuple[str, ...] = (),
                  safe_only: bool = False) -> dict[str, np.ndarray]:
    """All stored windows of one batch, env_id counted over the whole collection; with the sensing reality
    families applied and, if safe_only, without the windows that fail."""
    env, t0 = windows_lib.select_windows(traj, cfg, rng)
    cut = windows_lib.cut_windows(traj, env, t0, cfg)
    if safe_only:
        keep = ~cut["future_failure"].any(axis=-1)
        cut, env, t0 = {k: v[keep] for k, v in cut.items()}, env[keep], t0[keep]
    cut = reality_lib.perturb_windows(cut, reality, rng)
    sensed = windows_lib.sense_windows(reality_lib.sensed_world(world, reality).grid(), traj["pos_world"][env, t0],
                                       traj["yaw"][env, t0], sensing)
    return {**cut, **sensed, "env_id": (cut["env_id"] + env_start).astype(np.int32)}


def _advance_by_ticks(bar: tqdm.tqdm, n_envs: int, dt: float) -> Callable[[int], None]:
    """simulate's progress(ticks_done) callback: moves the bar by the sim-seconds of the new ticks."""
    seen = 0

    def on_ticks(ticks: int) -> None:
        nonlocal seen
        bar.update(n_envs * dt * (ticks - seen))
        seen = ticks

    return on_ticks


def collect_main(args: CollectArgs,
                 rollout_for: Callable[[CollectArgs, World], SimulateFn] = random_rollout_for) -> dict:
    """Runs a collection (see the module docstring); returns and prints its summary.

    rollout_for(args, world): the rollout of every batch (default: random commands on one shared Simulator).
    """
    args = resolve_args(args)
    progress = check_out_dir(args)
    out = args.out
    if progress is not None and (out / storage.METADATA_NAME).exists():
        print(f"{out} is already complete; nothing to resume")
        return storage.read_json(out / storage.METADATA_NAME)
    cfg = window_config(args.windows_per_env_s)
    sensing = windows_lib.SensingConfig()
    if progress is None:
        world = build_world(args.world, args.seed)
        simulate = rollout_for(args, world)  # loads a --planner-run: a bad one fails before --overwrite deletes
        if out.exists():
            shutil.rmtree(out)
        out.mkdir(parents=True)
        root = storage.create_store(out, world)
        progress = {"run": run_identity(args), "batches_done": 0, "windows": 0,
                    **dict.fromkeys(EPISODE_COUNTS, 0)}
        write_json_atomic(out / storage.PROGRESS_NAME, progress)
    else:
        root = storage.open_store(out, mode="r+")
        world = storage.read_world(root)
        storage.truncate_windows(root, progress["windows"])
        simulate = rollout_for(args, world)

    batches = part_batches(args.envs, args.batch_envs, args.part, args.parts)
    envs_of = [min(args.batch_envs, args.envs - b * args.batch_envs) for b in batches]
    started = time.perf_counter()
    total_s = sum(envs_of) * args.seconds
    done_s = sum(envs_of[:progress["batches_done"]]) * args.seconds
    with tqdm.tqdm(total=total_s, initial=done_s, unit="sim-s", desc=f"collect {args.platform}/{args.world}",
                   bar_format="{l_bar}{bar}| {n:.0f}/{total:.0f} sim-s [{elapsed}<{remaining}{postfix}]",
                   disable=None if args.progress else True) as bar:
        bar.set_postfix(windows=progress["windows"])
        for k in range(progress["batches_done"], len(batches)):
            b, n_envs = batches[k], envs_of[k]
            env_start = b * args.batch_envs
            key = jax.random.fold_in(jax.random.key(args.seed), b)
            traj = simulate(args.platform, world, args.backend, key, n_envs, args.seconds,
                            progress=_advance_by_ticks(bar, n_envs, cfg.dt))
            windows = batch_windows(traj, world, env_start, np.random.default_rng([args.seed, b]), cfg, sensing,
                                    args.reality, args.safe_only)
            storage.write_trajectories(root, traj, env_start, args.envs, math.gcd(args.batch_envs, MAX_CHUNK_ENVS))
            progress = {
                **progress,
                "batches_done": k + 1,  # of this part's batches
                "windows": storage.append_windows(root, windows),
                # .get: a progress file written before a counter existed resumes from 0 for it
                **{name: progress.get(name, 0) + count for name, count in windows_lib.episode_counts(traj).items()},
            }
            write_json_atomic(out / storage.PROGRESS_NAME, progress)
            bar.set_postfix(windows=progress["windows"])

    traj_group = root["trajectories"]
    metadata = {
        **run_identity(args),
        "windows": progress["windows"],
        **{name: progress.get(name, 0) for name in EPISODE_COUNTS},
        "records_per_env": int(traj_group["failed"].shape[1]),
        "proprio_dim": int(traj_group["proprio"].shape[2]),
        "dt": cfg.dt,
        "history_stride": cfg.history_stride,
        "window_config": dataclasses.asdict(cfg),
        **storage.window_record(root),
        "versions": package_versions(),
    }
    write_json_atomic(out / storage.METADATA_NAME, metadata)
    print(format_summary(metadata, out, time.perf_counter() - started))
    if not metadata["windows"]:  # nothing could train or evaluate on it: say so now, not at the next command
        raise ValueError(f"{out} holds no windows ({args.envs} envs x {args.seconds:g} s at --windows-per-env-s "
                         f"{args.windows_per_env_s:g}, none failing); collect again with --overwrite and more "
                         "--envs, --seconds or --windows-per-env-s")
    return storage.read_json(out / storage.METADATA_NAME)


def format_summary(metadata: dict, out: pathlib.Path, wall_s: float) -> str:
    m = metadata
    return "\n".join([
        f"collected {m['platform']} on {m['world']} (seed {m['seed']}, backend {m['backend']}): "
        f"{m['envs']} envs x {m['seconds']:g} s in {wall_s:.1f} s",
        f"  windows      {m['windows']}",
        f"  episodes     {m['episodes']}: {m['failed_episodes']} failed, {m['ended_episodes']} left the world"
        + (f" (WARNING: the physics of {m['unstable_episodes']} blew up; they ended there, no window spans it)"
           if m.get("unstable_episodes") else ""),
        f"  stored in    {out}  (open with fdm_jax.data.open_dataset)",
    ])
