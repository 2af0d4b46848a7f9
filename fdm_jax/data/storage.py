"""On-disk layout of a collection, written as it goes.

    DIR/
      collection.zarr/
        world/          heights [ny, nx], traversable [ny, nx]; attrs name, seed, origin, resolution
        trajectories/   one array per record field, [envs, T, ...], chunked along envs
        windows/        one array per window field, [N, ...], appended per batch, chunked along N
      progress.json     the run's arguments, batches finished, windows written (rewritten atomically
                        after every batch, so an interrupted run can resume)
      metadata.json     written last, atomically: its presence marks the collection complete

Only JSON files are replaced atomically (temp file, then rename); zarr chunks written by an
interrupted batch are simply rewritten (trajectories) or truncated away (windows) on resume.
"""

from __future__ import annotations

import json
import pathlib

import numpy as np
import zarr

from fdm_jax.terrain.grid import World

STORE_NAME = "collection.zarr"
PROGRESS_NAME = "progress.json"
METADATA_NAME = "metadata.json"
WINDOW_CHUNK = 256


def read_json(path: pathlib.Path) -> dict:
    return json.loads(pathlib.Path(path).read_text())


def create_store(out_dir: pathlib.Path, world: World) -> zarr.Group:
    """A new store under out_dir holding the world; trajectory and window arrays come with the data."""
    root = zarr.open_group(pathlib.Path(out_dir) / STORE_NAME, mode="w")
    group = root.create_group("world", attributes={
        "name": world.name, "seed": world.seed, "origin": list(world.origin),
        "resolution": world.resolution})
    group.create_array("heights", data=np.asarray(world.heights, np.float32))
    group.create_array("traversable", data=np.asarray(world.traversable, bool))
    root.create_group("trajectories")
    root.create_group("windows")
    return root


def open_store(out_dir: pathlib.Path, mode: str = "r") -> zarr.Group:
    """The store of a collection; mode 'r' to read, 'r+' to continue writing."""
    return zarr.open_group(pathlib.Path(out_dir) / STORE_NAME, mode=mode)


def read_world(root: zarr.Group) -> World:
    group = root["world"]
    attrs = group.attrs
    return World(attrs["name"], int(attrs["seed"]), group["heights"][...], group["traversable"][...],
                 tuple(attrs["origin"]), float(attrs["resolution"]))


def write_trajectories(root: zarr.Group, batch: dict[str, np.ndarray], env_start: int, n_envs: int,
                       chunk_envs: int) -> None:
    """Stores one batch of records [b, T, ...] at envs [env_start, env_start + b) of [n_envs, T, ...].

    Arrays are created on first use with one chunk per `chunk_envs` envs, so a batch aligned to
    chunk_envs writes whole chunks only and a rewritten batch never touches its neighbours.
    """
    group = root["trajectories"]
    for name, values in batch.items():
        values = np.asarray(values)
        if name not in group:
            group.create_array(name, shape=(n_envs,) + values.shape[1:], dtype=values.dtype,
                               chunks=(chunk_envs,) + values.shape[1:])
        group[name][env_start:env_start + len(values)] = values


def append_windows(root: zarr.Group, windows: dict[str, np.ndarray]) -> int:
    """Appends windows (dict of [M, ...] arrays) along N; returns the number of windows stored."""
    group = root["windows"]
    for name, values in windows.items():
        if name not in group:
            group.create_array(name, shape=(0,) + values.shape[1:], dtype=values.dtype,
                               chunks=(WINDOW_CHUNK,) + values.shape[1:])
        group[name].append(values)
    return count_windows(root)


def count_windows(root: zarr.Group) -> int:
    """Windows stored (0 before the first append); refuses arrays of unequal length."""
    lengths = {name: array.shape[0] for name, array in root["windows"].arrays()}
    if len(set(lengths.values())) > 1:
        raise ValueError(f"corrupt collection: window arrays differ in length {lengths}")
    return next(iter(lengths.values()), 0)


def truncate_windows(root: zarr.Group, n_windows: int) -> None:
    """Drops windows past n_windows (those of a batch interrupted before it was recorded as done)."""
    for _, array in root["windows"].arrays():
        array.resize((n_windows,) + array.shape[1:])


def window_arrays(root: zarr.Group) -> dict[str, zarr.Array]:
    return dict(root["windows"].arrays())
