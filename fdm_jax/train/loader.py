"""Host-side batching over datasets with the `len(ds)`, `ds[int array] -> dict`, `ds.metadata` interface."""

from collections.abc import Iterator, Sequence

import numpy as np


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


def holdout_split(n: int, fraction: float, seed: int, groups: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Random (train, validation) index split holding out about `fraction` of n windows (at least one each).

    groups: [n] ids (an env's windows overlap in time, so a window's neighbours in the training set would
    make validation optimistic): whole groups are held out, in random order, until the fraction is
    reached, but never all of them (one group always trains). Without groups (or with a single one)
    windows are held out one by one.
    """
    if n < 2:
        raise ValueError(f"a dataset of {n} windows cannot be split into training and validation; collect more")
    rng = np.random.default_rng(seed)
    n_val = min(max(1, int(round(fraction * n))), n - 1)
    if groups is not None and len(np.unique(groups)) > 1:
        ids, inverse, counts = np.unique(groups, return_inverse=True, return_counts=True)
        order = rng.permutation(len(ids))
        taken = np.cumsum(counts[order])
        held = order[: min(int(np.searchsorted(taken, n_val)) + 1, len(ids) - 1)]
        val = np.isin(inverse, held)
        return np.flatnonzero(~val), np.flatnonzero(val)
    order = rng.permutation(n)
    return np.sort(order[n_val:]), np.sort(order[:n_val])


def iterate_chunks(dataset, indices: np.ndarray, size: int) -> Iterator[dict]:
    """Yields dataset[indices[i : i + size]] for consecutive chunks (the last may be shorter)."""
    for start in range(0, len(indices), size):
        yield dataset[indices[start : start + size]]


def epoch_batches(indices: np.ndarray, batch_size: int, rng: np.random.Generator) -> list[np.ndarray]:
    """Shuffled full batches of `indices` (the remainder is dropped so every batch has one shape; a new
    shuffle each epoch gives every window its turn). Indices within a batch are sorted for storage reads."""
    shuffled = rng.permutation(indices)
    count = len(shuffled) // batch_size
    return [np.sort(shuffled[i * batch_size : (i + 1) * batch_size]) for i in range(count)]


def padded_batches(dataset, indices: np.ndarray, batch_size: int) -> Iterator[tuple[dict, np.ndarray]]:
    """Yields (batch, weight [batch_size]) covering `indices` once; the last batch is padded by repeating
    its first row with weight 0, so evaluation compiles for one shape and counts every window once."""
    for batch in iterate_chunks(dataset, indices, batch_size):
        n = len(next(iter(batch.values())))
        weight = np.zeros(batch_size, np.float32)
        weight[:n] = 1.0
        if n < batch_size:
            batch = {key: np.concatenate([v, np.repeat(v[:1], batch_size - n, axis=0)]) for key, v in batch.items()}
        yield batch, weight
