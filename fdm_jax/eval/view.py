"""`python -m fdm_jax view`: a rerun recording (.rrd) of a world, robot paths and planner candidates.

One recording, from one of three sources:
- `--data DIR`: a collection's world and the paths of its first `--envs` env slots, every episode of
  each, failures marked, the robots moving on the `sim_time` timeline;
- `--world nav2d|nav3d --planner P [--run RUN]`: `--episodes` episodes of the navigation benchmark (the
  world, tiles, goals and planner of `navigate` with the same --episodes and --seed), with the
  candidates of a few planning events coloured by their predicted failure probability (green safe, red
  failing) and the chosen one (the oracle plans from the true state: its path only);
- `--world W` alone: the world.
`--save-xml FILE` also writes the world with the robot as one MJCF file, heights inline, which opens in
MuJoCo's viewer (`python -m mujoco.viewer --mjcf FILE`). Open a recording with `rerun FILE.rrd`.

Entity paths: world/terrain (mesh), collection/env_E/{paths, failures}, collection/bases,
navigation/episode_I/{path, goal, base, candidates, chosen}. Units: metres, world frame, z up.
"""

from __future__ import annotations

import dataclasses
import math
import pathlib
from typing import Literal

import numpy as np

from fdm_jax.data import storage
from fdm_jax.io import OutFile, write_bytes_atomic
from fdm_jax.plan.episodes import BenchmarkConfig
from fdm_jax.plan.figures import RISK_CMAP, episode_events
from fdm_jax.plan.navigate import Benchmark, NavigateArgs, benchmark_world, setup_benchmark
from fdm_jax.plan.planners import PLANNERS
from fdm_jax.robots import PLATFORM_NAMES, get_platform
from fdm_jax.sim import env as env_lib
from fdm_jax.sim.backends import BACKEND_NAMES
from fdm_jax.sim.scene import build_spec
from fdm_jax.terrain import WORLD_NAMES, build_world
from fdm_jax.terrain.grid import World, height_at
from fdm_jax.terrain.worlds import NAV_KINDS

TIMELINE = "sim_time"
# Paths and candidates float this far above the terrain, so the mesh does not hide them.
LIFT_M = 0.05
FAILURE_RGB = (220, 40, 40)
PATH_RGB = (20, 20, 20)
CHOSEN_RGB = (31, 119, 180)
GOAL_RGB = (44, 160, 44)


@dataclasses.dataclass(frozen=True)
class ViewArgs:
    """A rerun recording of a world with a collection's paths or navigation episodes (module docstring)."""

    out: OutFile
    """The .rrd file to write."""
    data: pathlib.Path | None = None
    """A collection directory: its world and its robots' paths."""
    world: Literal[WORLD_NAMES] | None = None
    """A world to build (with --seed) when there is no --data: a training or test world, or nav2d / nav3d."""
    planner: Literal[PLANNERS] | None = None
    """Run navigation episodes with this planner (fdm, kim, heuristic, oracle) on --world nav2d or nav3d."""
    run: pathlib.Path | None = None
    """Training run of the fdm or kim planner."""
    episodes: int = 4
    """Navigation episodes, at least 1 (as `navigate --episodes`)."""
    envs: int = 16
    """Env slots of the collection drawn, at least 1."""
    seed: int = 0
    """Seeds the world and the navigation episodes (as `navigate --seed`)."""
    platform: Literal[PLATFORM_NAMES] | None = None
    """Robot of --save-xml and of the heuristic or oracle (default: the collection's or run's, else quadruped)."""
    backend: Literal[BACKEND_NAMES] = "auto"
    """Physics backend of the navigation episodes."""
    path_weight: float = 0.0
    """The planner's per-step goal term (as `navigate --path-weight`)."""
    max_vertices: int = 250_000
    """The terrain mesh is max-pooled down to at most this many vertices, at least 1 (walls and pillars stay
    up)."""
    save_xml: OutFile | None = None
    """Also write the world and robot as one MJCF file for MuJoCo's viewer."""


def _rerun():
    """rerun-sdk, imported on use: the rest of fdm_jax (and this command's --help) runs without it."""
    try:
        import rerun
    except ModuleNotFoundError as err:
        raise ModuleNotFoundError("python -m fdm_jax view needs rerun-sdk: pip install -e '.[view]' "
                                  "(make setup installs it)") from err
    return rerun


def check_args(args: ViewArgs) -> None:
    """Raises ValueError naming the first bad field and what to pass instead."""
    if (args.data is None) == (args.world is None):
        raise ValueError("pass either --data COLLECTION_DIR or --world NAME (not both)")
    if args.data is not None and args.planner is not None:
        raise ValueError("--planner runs navigation episodes on --world nav2d or nav3d; leave out --data")
    if args.world is not None and args.world not in WORLD_NAMES + tuple(NAV_KINDS):
        raise ValueError(f"unknown --world {args.world!r}; valid: {', '.join(WORLD_NAMES + tuple(NAV_KINDS))}")
    if args.planner is not None and args.planner not in PLANNERS:
        raise ValueError(f"unknown --planner {args.planner!r}; valid: {', '.join(PLANNERS)}")
    if args.planner is not None and args.world not in NAV_KINDS:
        raise ValueError(f"--planner needs a planning world: --world {' or '.join(NAV_KINDS)}")
    if args.platform is not None and args.platform not in PLATFORM_NAMES:
        raise ValueError(f"unknown --platform {args.platform!r}; valid: {', '.join(PLATFORM_NAMES)}")
    for name in ("episodes", "envs", "max_vertices"):
        if getattr(args, name) < 1:
            raise ValueError(f"--{name.replace('_', '-')} must be a positive integer, got {getattr(args, name)}")
    if args.out.suffix != ".rrd":
        raise ValueError(f"--out {args.out}: name a .rrd file")


def terrain_mesh(world: World, max_vertices: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The height grid as a triangle mesh: vertices [V, 3] world m, triangles [F, 3] vertex indices and
    vertex colours [V, 3] uint8 by height. Blocks of s x s grid vertices are max-pooled into one, with s
    the smallest stride that keeps V <= max_vertices, so a wall one cell thick stays a wall."""
    import matplotlib

    ny, nx = world.heights.shape
    stride = max(1, math.ceil(math.sqrt(ny * nx / max_vertices)))
    rows, cols = -(-ny // stride), -(-nx // stride)
    padded = np.full((rows * stride, cols * stride), -np.inf, np.float32)
    padded[:ny, :nx] = world.heights
    z = padded.reshape(rows, stride, cols, stride).max(axis=(1, 3))
    # Pooled vertices spread evenly over the grid's extent (each within a block of its own), so the mesh
    # covers the whole world.
    x = world.origin[0] + np.linspace(0.0, (nx - 1) * world.resolution, cols)
    y = world.origin[1] + np.linspace(0.0, (ny - 1) * world.resolution, rows)
    gx, gy = np.meshgrid(x, y)
    vertices = np.stack([gx, gy, z], axis=-1).reshape(-1, 3).astype(np.float32)
    index = np.arange(rows * cols).reshape(rows, cols)
    a, b, c, d = index[:-1, :-1], index[:-1, 1:], index[1:, :-1], index[1:, 1:]
    triangles = np.concatenate([np.stack([a, b, d], -1).reshape(-1, 3), np.stack([a, d, c], -1).reshape(-1, 3)])
    span = max(float(z.max() - z.min()), 1e-6)
    colors = matplotlib.colormaps["terrain"](0.25 + 0.6 * (z.ravel() - z.min()) / span)[:, :3]
    return vertices, triangles.astype(np.uint32), (colors * 255).astype(np.uint8)


def risk_colors(risk: np.ndarray) -> np.ndarray:
    """[K] failure probabilities -> [K, 3] uint8, the colour map of the episode figures."""
    import matplotlib

    return (matplotlib.colormaps[RISK_CMAP](np.clip(risk, 0.0, 1.0))[:, :3] * 255).astype(np.uint8)


def lifted(world: World, xy: np.ndarray) -> np.ndarray:
    """[..., 2] world xy -> [..., 3] points LIFT_M above the terrain."""
    z = np.asarray(height_at(world.grid(), np.asarray(xy, np.float32))) + LIFT_M
    return np.concatenate([xy, z[..., None]], axis=-1)


def log_world(rec, world: World, max_vertices: int) -> None:
    rr = _rerun()

    vertices, triangles, colors = terrain_mesh(world, max_vertices)
    rec.log("world/terrain", rr.Mesh3D(vertex_positions=vertices, triangle_indices=triangles, vertex_colors=colors),
            static=True)


def log_moving_points(rec, entity: str, times_s: np.ndarray, points: np.ndarray, visible: np.ndarray,
                      color, radius: float) -> None:
    """Points that move: per time t [T], the points [N, T, 3] where visible [N, T] is set, in one batch."""
    rr = _rerun()

    per_time = [points[visible[:, t], t] for t in range(len(times_s))]
    rec.send_columns(entity, indexes=[rr.TimeColumn(TIMELINE, duration=times_s)],
                     columns=rr.Points3D.columns(positions=np.concatenate(per_time)).partition(
                         [len(p) for p in per_time]))
    rec.log(entity, rr.Points3D.from_fields(colors=[color], radii=[radius]), static=True)


def log_collection(rec, root, envs: int, dt_s: float) -> None:
    """The first `envs` env slots' paths (one strip per episode), failure points and moving bases; records
    are dt_s apart."""
    rr = _rerun()

    group = root["trajectories"]
    n = min(envs, group["pos_world"].shape[0])
    pos, episode = group["pos_world"][:n], group["episode"][:n]
    valid, failed = group["valid"][:n], group["failed"][:n]
    for env in range(n):
        strips = [pos[env, (episode[env] == e) & valid[env]] for e in np.unique(episode[env][valid[env]])]
        rec.log(f"collection/env_{env}/paths", rr.LineStrips3D([s for s in strips if len(s) > 1], colors=[PATH_RGB],
                                                              radii=[0.02]), static=True)
        if failed[env].any():
            rec.log(f"collection/env_{env}/failures", rr.Points3D(pos[env, failed[env]], colors=[FAILURE_RGB],
                                                                  radii=[0.08]), static=True)
    times = np.arange(pos.shape[1]) * dt_s
    log_moving_points(rec, "collection/bases", times, pos, valid, CHOSEN_RGB, 0.12)


def log_navigation(rec, bench: Benchmark, episodes: int, cfg: BenchmarkConfig) -> None:
    """Runs the benchmark's first episodes as `navigate` does and logs each one's path, goal, base and
    planning events."""
    rr = _rerun()

    row = next(iter(bench.rows))
    loop = bench.loop(row)
    results, loop_result = bench.run(loop, row, 0, episodes, cfg)
    pos = loop_result.records["pos_world"]
    times = np.arange(pos.shape[1]) * env_lib.CONTROL_DT
    for env in range(episodes):
        end = int(round(results.path_time[env] / env_lib.CONTROL_DT))
        entity = f"navigation/episode_{env}"
        rec.log(f"{entity}/path", rr.LineStrips3D([pos[env, :end + 1]], colors=[PATH_RGB], radii=[0.03]), static=True)
        rec.log(f"{entity}/goal", rr.Points3D(lifted(bench.world, bench.goals[env][None]), colors=[GOAL_RGB],
                                              radii=[cfg.success_radius_m]), static=True)
        shown = np.arange(pos.shape[1])[None] <= end
        log_moving_points(rec, f"{entity}/base", times, pos[env:env + 1], shown, CHOSEN_RGB, 0.12)
        if bench.planner.on_decide is not None:
            continue
        for event in episode_events(loop, bench.planner.model.params, loop_result, bench.keys, env, end):
            rec.set_time(TIMELINE, duration=event.tick * env_lib.CONTROL_DT)
            paths = lifted(bench.world, event.paths)
            rec.log(f"{entity}/candidates", rr.LineStrips3D(paths, colors=risk_colors(event.risk), radii=[0.005]))
            rec.log(f"{entity}/chosen", rr.LineStrips3D([paths[np.argmax(event.rewards)]], colors=[CHOSEN_RGB],
                                                        radii=[0.02]))


def save_world_xml(path: pathlib.Path, world: World, platform: str) -> None:
    """The world and the platform's robot as one MJCF file (heights inline), written atomically."""
    spec = build_spec(get_platform(platform).mjcf_path, world)
    spec.compile()  # to_xml writes a compiled spec only
    write_bytes_atomic(path, spec.to_xml().encode())


def view_main(args: ViewArgs, cfg: BenchmarkConfig = BenchmarkConfig()) -> pathlib.Path:
    """Writes the recording (module docstring) and returns its path."""
    rr = _rerun()

    check_args(args)
    platform, bench = args.platform, None
    if args.data is not None:
        root = storage.open_store(args.data)
        world = storage.read_world(root)
        meta = storage.read_json(args.data / storage.METADATA_NAME)
        platform = platform or meta["platform"]
    elif args.planner is not None:
        bench = setup_benchmark(NavigateArgs(
            world=args.world, planner=args.planner, out=args.out.parent, run=args.run, episodes=args.episodes,
            batch_envs=args.episodes, platform=args.platform, backend=args.backend, seed=args.seed,
            path_weight=args.path_weight), cfg)
        world, platform = bench.world, bench.sim.platform.name
    elif args.world in NAV_KINDS:
        world = benchmark_world(args.world, args.seed, args.episodes)[0]
    else:
        world = build_world(args.world, args.seed)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    partial = args.out.with_name(args.out.name + ".partial")
    rec = rr.RecordingStream("fdm_jax")
    rec.save(partial)
    rec.log("/", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    log_world(rec, world, args.max_vertices)
    if args.data is not None:
        log_collection(rec, root, args.envs, float(meta["dt"]))
    elif bench is not None:
        log_navigation(rec, bench, args.episodes, cfg)
    rec.flush()
    rec.disconnect()
    partial.replace(args.out)
    if args.save_xml is not None:
        save_world_xml(args.save_xml, world, platform or "quadruped")
    also = f" and {args.save_xml}" if args.save_xml else ""
    print(f"wrote {args.out}{also}; open it with `rerun {args.out}`")
    return args.out
