"""Data: command sampling, collection, storage, windowing and the training-window dataset."""

from fdm_jax.data.dataset import WindowDataset, open_dataset

__all__ = ["WindowDataset", "open_dataset"]
