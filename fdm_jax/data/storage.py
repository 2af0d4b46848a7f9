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

metadata.json["integrity"] records, per window array, its shape, dtype and a BLAKE2b digest of its
values (`window_record`); `check_integrity` compares a store with it (`fdm_jax.data.open_dataset`).
"""

from __future__ import annotations

import hashlib
import json
import pathlib

import numpy as np
import zarr

from fdm_jax.io import write_json_atomic
from fdm_jax.terrain.grid import World

STORE_NAME = "collection.zarr"
PROGRESS_NAME = "progress.json"
METADATA_NAME = "metadata.json"
PART_PREFIX = "part_"  # OUT/part_K: part K of a collection split with collect --part K --parts N
WINDOW_CHUNK = 256


def is_collection(path: pathlib.Path) -> bool:
    """Whether `path` holds a collection, finished or not (its store, progress or metadata)."""
    return any((pathlib.Path(path) / name).exists() for name in (STORE_NAME, PROGRESS_NAME, METADATA_NAME))


def read_json(path: pathlib.Path) -> dict:
    """A collection's JSON file; a damaged one is a ValueError naming it."""
    try:
        return json.loads(pathlib.Path(path).read_text())
    except json.JSONDecodeError as err:
        raise ValueError(f"{path} is corrupt ({err}); collect again (--overwrite) or restore it from a copy") from err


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
    """Appends windows (dict of [M, ...] arrays) along N; returns the number of windows stored.

    Every chunk is written, even one that holds only the fill value (zarr skips those by default), so a
    chunk file that is missing later means damage, not zeros (`check_integrity`)."""
    group = root["windows"]
    with zarr.config.set({"array.write_empty_chunks": True}):
        for name, values in windows.items():
            if name not in group:
                group.create_array(name, shape=(0,) + values.shape[1:], dtype=values.dtype,
                                   chunks=(WINDOW_CHUNK,) + values.shape[1:])
            group[name].append(values)
    return count_windows(root)


def write_collection(out_dir: pathlib.Path, world: World, windows: dict[str, np.ndarray], metadata: dict) -> dict:
    """A complete collection of windows (dict of [N, ...] arrays) made at once, without trajectories: the
    store, then metadata.json (metadata, the window count, fields and integrity) written last, as `collect`
    marks completion. Returns what metadata.json holds. Refuses a directory that already holds a
    collection: its metadata.json would mark the half-written store as complete."""
    if (pathlib.Path(out_dir) / METADATA_NAME).exists():
        raise FileExistsError(f"{out_dir} already holds a collection; name a new directory (or remove it)")
    root = create_store(out_dir, world)
    metadata = {**metadata, "windows": append_windows(root, windows), **window_record(root)}
    write_json_atomic(pathlib.Path(out_dir) / METADATA_NAME, metadata)
    return metadata


def count_windows(root: zarr.Group) -> int:
    """Windows stored (0 before the first append); refuses arrays of unequal length."""
    lengths = {name: array.shape[0] for name, array in root["windows"].arrays()}
    if len(set(lengths.values())) > 1:
        raise ValueError(f"corrupt collection {root.store}: window arrays differ in length {lengths}; collect "
                         "it again (--overwrite)")
    return next(iter(lengths.values()), 0)


def truncate_windows(root: zarr.Group, n_windows: int) -> None:
    """Drops windows past n_windows (those of a batch interrupted before it was recorded as done)."""
    for _, array in root["windows"].arrays():
        array.resize((n_windows,) + array.shape[1:])


def window_arrays(root: zarr.Group) -> dict[str, zarr.Array]:
    return dict(root["windows"].arrays())


def array_digest(array) -> str:
    """BLAKE2b (128 bit) of an array's values in C order, read a few chunks at a time."""
    digest = hashlib.blake2b(digest_size=16)
    step = 16 * WINDOW_CHUNK
    for start in range(0, array.shape[0], step):
        digest.update(np.ascontiguousarray(array[start:start + step]).tobytes())
    return digest.hexdigest()


def window_record(root: zarr.Group) -> dict:
    """What metadata.json records of the stored windows: "fields" (per window: shape, dtype name) and
    "integrity" (per array: shape, dtype, digest)."""
    arrays = window_arrays(root)
    return {"fields": {name: [list(a.shape[1:]), str(a.dtype)] for name, a in arrays.items()},
            "integrity": {name: {"shape": list(a.shape), "dtype": str(a.dtype), "digest": array_digest(a)}
                          for name, a in arrays.items()}}


def _array_file(where: pathlib.Path, name: str) -> pathlib.Path:
    return pathlib.Path(where) / STORE_NAME / "windows" / name


CORRUPT_FIX = "collect it again (or restore it from a copy)"


def check_integrity(root: zarr.Group, expected: dict, where: pathlib.Path) -> None:
    """Raises ValueError naming the array and its directory if the store's windows differ from `expected`
    (metadata.json["integrity"]): an array missing or extra, a shape or dtype changed, or a chunk file gone
    (zarr would read it back as zeros). Lists the store; reads no values."""
    arrays = window_arrays(root)
    missing, extra = sorted(set(expected) - set(arrays)), sorted(set(arrays) - set(expected))
    if missing or extra:
        raise ValueError(f"corrupt collection at {where}: window arrays {missing} missing, {extra} unexpected "
                         f"(metadata.json lists {sorted(expected)}); {CORRUPT_FIX}")
    for name, array in arrays.items():
        want = expected[name]
        if list(array.shape) != list(want["shape"]) or str(array.dtype) != want["dtype"]:
            raise ValueError(f"corrupt collection: {_array_file(where, name)} is {list(array.shape)} {array.dtype}, "
                             f"metadata.json says {want['shape']} {want['dtype']}; {CORRUPT_FIX}")
        if array.nchunks_initialized < array.nchunks:
            raise ValueError(f"corrupt collection: {_array_file(where, name)} lacks "
                             f"{array.nchunks - array.nchunks_initialized} of its {array.nchunks} chunk files; "
                             f"{CORRUPT_FIX}")


def check_digests(arrays: dict, expected: dict, where: pathlib.Path) -> None:
    """Raises ValueError naming the array if its values (numpy or zarr arrays) no longer have the digest
    recorded at collection time: a damaged chunk is found even where it still decodes."""
    for name, array in arrays.items():
        try:
            digest = array_digest(array)
        except Exception as err:  # a chunk that no longer decodes: zstd, blosc or shape errors
            raise ValueError(f"corrupt collection: {_array_file(where, name)} cannot be read "
                             f"({type(err).__name__}: {err}); {CORRUPT_FIX}") from err
        if digest != expected[name]["digest"]:
            raise ValueError(f"corrupt collection: the values of {_array_file(where, name)} differ from those "
                             f"collected (digest {digest}, recorded {expected[name]['digest']}); {CORRUPT_FIX}")
