"""Random access to the training windows of a finished collection, of its parts, or of several."""

from __future__ import annotations

import pathlib
from collections.abc import Sequence

import numpy as np

from fdm_jax.data import storage
from fdm_jax.terrain.grid import World

# Windows take about 15 kB each (the height scan dominates), so 100k windows fit well under this;
# reading random batches from memory is far faster than decoding zarr chunks per batch.
DEFAULT_MAX_MEMORY_BYTES = 4 * 2**30


class WindowDataset:
    """The windows of one collection directory.

    `ds[idx]` with an int array idx [B] returns a dict of numpy arrays [B, ...] (see
    `fdm_jax.data.windows.cut_windows` and `sense_windows` for the fields); with an int, one window.
    Datasets up to max_memory_bytes are read into memory when opened, larger ones are read from the
    store per call (indices sorted and deduplicated, so each chunk is decoded once per call).

    Opening checks the store against metadata.json's integrity record (arrays, shapes, dtypes, chunk
    files present); verify=True also recomputes every array's digest. Collections written before the
    record existed are checked against metadata.json["fields"] only.
    """

    def __init__(self, path: pathlib.Path, max_memory_bytes: int = DEFAULT_MAX_MEMORY_BYTES, verify: bool = False):
        self.path = pathlib.Path(path)
        metadata_path = self.path / storage.METADATA_NAME
        if self.path.is_file():
            directory = f": pass its directory {self.path.parent}" if storage.is_collection(self.path.parent) else ""
            raise NotADirectoryError(f"{self.path} is a file, not a collection{directory}")
        if not self.path.is_dir():
            raise FileNotFoundError(f"no collection at {self.path}: run `python -m fdm_jax collect --out {self.path}`")
        if not metadata_path.exists() and (self.path / "run.json").exists():
            raise ValueError(f"{self.path} is a training run, not a collection: pass the --out of "
                             "`python -m fdm_jax collect` (a run's data are listed in its run.json)")
        if not metadata_path.exists():
            raise ValueError(
                f"incomplete collection at {self.path}: {storage.METADATA_NAME} is missing, so the run "
                "was interrupted or is still going; rerun the same collect command with --resume")
        self.metadata = storage.read_json(metadata_path)
        if "windows" not in self.metadata or "fields" not in self.metadata:
            raise ValueError(f"{metadata_path} is not a collection's metadata (no 'windows' or 'fields'): "
                             "is this a training run? Pass the --out of `python -m fdm_jax collect`")
        try:
            self._root = storage.open_store(self.path)
        except Exception as err:  # zarr raises its own errors for a missing or damaged zarr.json
            raise ValueError(f"the store of {self.path} cannot be opened ({type(err).__name__}: {err}); "
                             "collect it again") from err
        arrays = storage.window_arrays(self._root)
        integrity = self.metadata.get("integrity")
        if integrity:
            storage.check_integrity(self._root, integrity, self.path)
        elif set(arrays) != set(self.metadata["fields"]):
            raise ValueError(f"corrupt collection at {self.path}: window arrays {sorted(arrays)}, metadata.json "
                             f"lists {sorted(self.metadata['fields'])}; collect it again")
        self._len = storage.count_windows(self._root)
        if self._len == 0:
            raise ValueError(f"collection at {self.path} holds no windows: collect more envs or seconds")
        if self._len != self.metadata["windows"]:
            raise ValueError(f"corrupt collection at {self.path}: {self._len} windows stored, "
                             f"metadata.json says {self.metadata['windows']}; collect it again")
        if sum(a.nbytes for a in arrays.values()) <= max_memory_bytes:
            self._arrays = {name: _read(a, self.path / storage.STORE_NAME / "windows" / name)
                            for name, a in arrays.items()}
        else:
            self._arrays = arrays
        if verify and integrity:
            storage.check_digests(self._arrays, integrity, self.path)

    @property
    def platform(self) -> str:
        return self.metadata["platform"]

    @property
    def fields(self) -> dict[str, tuple[tuple[int, ...], str]]:
        """Per field: (shape of one window, dtype name)."""
        return {name: (tuple(a.shape[1:]), str(a.dtype)) for name, a in self._arrays.items()}

    def world(self) -> World:
        """The world the data was collected in (heights, spawn mask, origin, resolution, name, seed)."""
        return storage.read_world(self._root)

    def __len__(self) -> int:
        return self._len

    def column(self, name: str) -> np.ndarray:
        """Field `name` of every window, [len, ...] (e.g. env_id, to split by env)."""
        if name not in self._arrays:
            raise KeyError(f"collection at {self.path} has no field {name!r}; fields: {sorted(self._arrays)}")
        return np.asarray(self._arrays[name][...])

    def __getitem__(self, idx) -> dict[str, np.ndarray]:
        idx = np.asarray(idx)
        if not np.issubdtype(idx.dtype, np.integer):
            raise TypeError(f"index windows with integers, got dtype {idx.dtype}")
        if idx.size and (idx.min() < 0 or idx.max() >= self._len):
            raise IndexError(f"window index out of range [0, {self._len}): min {idx.min()}, max {idx.max()}")
        if isinstance(next(iter(self._arrays.values())), np.ndarray):
            return {name: a[idx] for name, a in self._arrays.items()}
        unique, inverse = np.unique(idx.ravel(), return_inverse=True)
        return {name: a.oindex[unique][inverse].reshape(idx.shape + a.shape[1:])
                for name, a in self._arrays.items()}


def _read(array, file: pathlib.Path) -> np.ndarray:
    try:
        return array[...]
    except Exception as err:  # a chunk that no longer decodes
        raise ValueError(f"corrupt collection: {file} cannot be read ({type(err).__name__}: {err}); "
                         f"{storage.CORRUPT_FIX}") from err


def open_dataset(path, max_memory_bytes: int = DEFAULT_MAX_MEMORY_BYTES, verify: bool = False):
    """The windows collected under path (the --out of `python -m fdm_jax collect`, or of its parts: a
    `PartedDataset`); verify: also check every array's digest against the one recorded at collection time
    (reads everything once)."""
    path = pathlib.Path(path)
    if path.is_dir() and not (path / storage.METADATA_NAME).exists() and any(path.glob(f"{storage.PART_PREFIX}*")):
        return PartedDataset(path, max_memory_bytes, verify)
    return WindowDataset(path, max_memory_bytes, verify)


class ConcatDataset:
    """Several datasets of one platform seen as one; indices run through them in order."""

    def __init__(self, datasets: Sequence):
        if not datasets:
            raise ValueError("no datasets given; pass at least one --data directory")
        platforms = {ds.metadata.get("platform") for ds in datasets}
        if len(platforms) != 1:
            raise ValueError(f"datasets of different platforms {sorted(map(str, platforms))} cannot be mixed")
        self.datasets = list(datasets)
        self.metadata = dict(datasets[0].metadata)
        self._starts = np.cumsum([0] + [len(ds) for ds in datasets])

    def __len__(self) -> int:
        return int(self._starts[-1])

    def column(self, name: str) -> np.ndarray:
        return np.concatenate([ds.column(name) for ds in self.datasets])

    def env_groups(self) -> np.ndarray | None:
        """[len] int64 id of each window's env (dataset, env_id), or None where windows carry no env_id."""
        try:
            return np.concatenate([(k << 32) + ds.column("env_id").astype(np.int64)
                                   for k, ds in enumerate(self.datasets)])
        except KeyError:
            return None

    def __getitem__(self, idx: np.ndarray) -> dict:
        idx = np.asarray(idx)
        which = np.searchsorted(self._starts, idx, side="right") - 1
        parts = [
            self.datasets[d][idx[which == d] - self._starts[d]] for d in np.unique(which)
        ]
        merged = {key: np.concatenate([p[key] for p in parts]) for key in parts[0]}
        # Undo the grouping by dataset so rows follow `idx`.
        order = np.argsort(np.argsort(which, kind="stable"), kind="stable")
        return {key: value[order] for key, value in merged.items()}


# Per part: what differs between the parts of one collection (the rest of metadata.json must agree).
_PART_FIELDS = ("part", "windows", "integrity", "versions", "episodes", "failed_episodes",
                "ended_episodes", "unstable_episodes")
_SUMMED = ("windows", "episodes", "failed_episodes", "ended_episodes", "unstable_episodes")


class PartedDataset:
    """The parts of one collection (`collect --part K --parts N`, each in DIR/part_K) as the collection they
    split: the windows in the order the unsplit collection stores them, so training on the parts equals
    training on it. Opening refuses a missing or unfinished part and parts of different collections (other
    platform, world, seed, sizes or window configuration)."""

    def __init__(self, path: pathlib.Path, max_memory_bytes: int = DEFAULT_MAX_MEMORY_BYTES, verify: bool = False):
        self.path = pathlib.Path(path)
        found = sorted(self.path.glob(f"{storage.PART_PREFIX}*"))
        first = WindowDataset(found[0], max_memory_bytes, verify)
        parts = first.metadata["parts"]
        expected = [self.path / f"{storage.PART_PREFIX}{k}" for k in range(parts)]
        missing = [str(p) for p in expected if not (p / storage.METADATA_NAME).exists()]
        if missing or sorted(found) != sorted(expected):
            extra = sorted(set(map(str, found)) - set(map(str, expected)))
            raise ValueError(f"{self.path} holds a collection split into {parts} parts, but "
                             + (f"{', '.join(missing)} {'is' if len(missing) == 1 else 'are'} missing or unfinished"
                                if missing else f"{', '.join(extra)} do not belong to it")
                             + "; collect each with `collect --part K --parts N` (or --resume it)")
        self.parts = [first] + [WindowDataset(p, max_memory_bytes, verify) for p in expected[1:]]
        shared = {k: v for k, v in first.metadata.items() if k not in _PART_FIELDS}
        for k, part in enumerate(self.parts):
            if part.metadata["part"] != k:
                raise ValueError(f"{part.path} says it is part {part.metadata['part']}, its name says {k}: "
                                 "collect it again into the directory of its part")
            theirs = {key: v for key, v in part.metadata.items() if key not in _PART_FIELDS}
            differ = sorted(key for key in set(shared) | set(theirs) if shared.get(key) != theirs.get(key))
            if differ:
                detail = ", ".join(f"{key} {shared.get(key)!r} vs {theirs.get(key)!r}" for key in differ)
                raise ValueError(f"{part.path} is not a part of the collection {self.parts[0].path} belongs to "
                                 f"({detail}); every part needs the same collect arguments but --part")
        self.metadata = {**shared, "parts": 1, "part": 0,
                         **{key: sum(p.metadata.get(key, 0) for p in self.parts) for key in _SUMMED}}
        self._windows = ConcatDataset(self.parts)
        batch = np.concatenate([p.column("env_id") // shared["batch_envs"] for p in self.parts])
        self._order = np.argsort(batch, kind="stable")  # unsplit position -> position in the parts' sequence

    @property
    def platform(self) -> str:
        return self.metadata["platform"]

    @property
    def fields(self) -> dict[str, tuple[tuple[int, ...], str]]:
        return self.parts[0].fields

    def world(self) -> World:
        return self.parts[0].world()

    def __len__(self) -> int:
        return len(self._windows)

    def column(self, name: str) -> np.ndarray:
        return self._windows.column(name)[self._order]

    def __getitem__(self, idx) -> dict[str, np.ndarray]:
        idx = np.asarray(idx)
        if idx.ndim == 0:
            return {name: value[0] for name, value in self[idx[None]].items()}
        if idx.size and (idx.min() < 0 or idx.max() >= len(self)):
            raise IndexError(f"window index out of range [0, {len(self)}): min {idx.min()}, max {idx.max()}")
        return self._windows[self._order[idx]]
