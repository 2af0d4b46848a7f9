"""Data: command sampling, collection, storage, windowing and the training-window dataset.

May import: core, terrain, robots, sim. Planner-driven collection is composed above (fdm_jax.plan.driven).
"""

from fdm_jax.data.dataset import PartedDataset, WindowDataset, open_dataset

__all__ = ["PartedDataset", "WindowDataset", "open_dataset"]
