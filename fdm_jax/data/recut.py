"""`python -m fdm_jax recut`: new training windows cut from a collection's stored trajectories, without
simulating again.

A collection keeps every env's records, so windows can be drawn again at another density
(`--windows-per-env-s`: denser windows of the same rollouts cost no simulation) or with another selection
seed. Batch b draws from the (seed, b) stream exactly as `collect` does, so a recut at the collection's own
density and seed gives its windows back, window for window. The recut collection holds windows and the
world only (no trajectories: they stay in the source, which its metadata names); it is written to a
temporary directory and renamed when complete, so an interrupted recut leaves nothing behind.
"""

from __future__ import annotations

import dataclasses
import pathlib
import shutil

import numpy as np

from fdm_jax.configs import config_from_dict
from fdm_jax.data import storage
from fdm_jax.data import windows as windows_lib
from fdm_jax.data.collect import batch_windows, part_batches
from fdm_jax.io import OutDir, write_json_atomic


@dataclasses.dataclass(frozen=True)
class RecutArgs:
    """Cut new windows from the trajectories of a finished collection into a new collection."""

    data: pathlib.Path
    """The collection to cut from (the --out of `python -m fdm_jax collect`, holding its trajectories)."""
    out: OutDir
    """The new collection; refused if it exists, unless --overwrite."""
    windows_per_env_s: float = windows_lib.WindowConfig.windows_per_env_s
    """Random windows drawn per simulated env-second, >= 0 (pre-failure windows come on top)."""
    seed: int | None = None
    """Seed of the window selection (default: the collection's own seed, as `collect` drew them)."""
    overwrite: bool = False
    """Replace an existing collection at --out."""


def _source(path: pathlib.Path) -> tuple[dict, object]:
    """(metadata, store) of a finished collection that holds trajectories; raises naming what is missing."""
    metadata_path = path / storage.METADATA_NAME
    if not metadata_path.exists():
        raise FileNotFoundError(f"no finished collection at {path} ({storage.METADATA_NAME} is missing): pass the "
                                "--out of a finished `python -m fdm_jax collect`")
    metadata = storage.read_json(metadata_path)
    root = storage.open_store(path)
    if "failed" not in root["trajectories"]:
        if "bag" in metadata:
            raise ValueError(f"{path} was imported from the bag {metadata['bag']} and holds no trajectories: "
                             "import the bag again with another --windows-per-env-s or --seed")
        raise ValueError(f"{path} holds windows but no trajectories (it was itself recut from "
                         f"{metadata.get('recut_from', 'another collection')}): recut from the original collection")
    return metadata, root


def _check_out(args: RecutArgs) -> None:
    data, out = args.data.resolve(), args.out.resolve()
    if out == data or data in out.parents:
        raise ValueError(f"--out {args.out} lies in --data {args.data}: write the recut collection elsewhere")
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        if not args.overwrite:
            raise FileExistsError(f"{args.out} exists; pass --overwrite to replace it")
        if not storage.is_collection(out):
            raise FileExistsError(f"{args.out} exists and is not a fdm_jax collection; refusing to delete it")


def recut_main(args: RecutArgs) -> dict:
    """Cuts the windows (module docstring); returns the new collection's metadata."""
    if not 0 <= args.windows_per_env_s < float("inf"):
        raise ValueError(f"--windows-per-env-s must be >= 0, got {args.windows_per_env_s}")
    source, root = _source(args.data)
    _check_out(args)
    seed = source["seed"] if args.seed is None else args.seed
    cfg = dataclasses.replace(config_from_dict(windows_lib.WindowConfig, source["window_config"]),
                              windows_per_env_s=args.windows_per_env_s)
    world = storage.read_world(root)
    trajectories = root["trajectories"]
    envs, batch_envs = source["envs"], source["batch_envs"]
    batches = part_batches(envs, batch_envs, source.get("part", 0), source.get("parts", 1))
    building = args.out.with_name(args.out.name + ".recut-partial")
    shutil.rmtree(building, ignore_errors=True)
    building.mkdir(parents=True)
    target = storage.create_store(building, world)
    windows = 0
    for b in batches:
        start = b * batch_envs
        traj = {name: array[start:min(start + batch_envs, envs)] for name, array in trajectories.arrays()}
        cut = batch_windows(traj, world, start, np.random.default_rng([seed, b]), cfg, windows_lib.SensingConfig(),
                            tuple(source.get("reality", ())), source.get("safe_only", False))
        windows = storage.append_windows(target, cut)
    # "seed" stays the collection's (it made the world, spawns and commands); the windows' own is beside it.
    metadata = {**source, "selection_seed": seed, "windows_per_env_s": args.windows_per_env_s,
                "window_config": dataclasses.asdict(cfg), "windows": windows, "recut_from": str(args.data.resolve()),
                **storage.window_record(target)}
    write_json_atomic(building / storage.METADATA_NAME, metadata)
    if args.out.exists():
        shutil.rmtree(args.out)
    building.rename(args.out)
    print(f"recut {args.data} at {args.windows_per_env_s:g} windows per env-second (seed {seed}): "
          f"{source['windows']} -> {windows} windows in {args.out}")
    return metadata
