"""Host-side batching over datasets with the `len(ds)`, `ds[int array] -> dict`, `ds.metadata` interface."""

from collections.abc import Iterator

import numpy as np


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
