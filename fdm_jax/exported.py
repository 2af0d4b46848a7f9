"""Running an exported planner (`python -m fdm_jax export`) with JAX alone: no flax, no training code.

The file is a zip archive of
    export.json     the sidecar: input and output names, shapes and dtypes, platforms, the MPPI config,
                    the run it came from, the jax version that wrote it
    planner.jax     the planner step, serialized `jax.export` (StableHLO), for a batch of B robots:
                    (mean [B, T, 3], observation {field: [B, ...]}, goal_xy [B, 2], key_data [B, 2] uint32)
                      -> (mean [B, T, 3], command [B, 3], info {commands, pose, failure_prob, reward})
    predict.jax     the model's predict: windows {field: [N, ...]} -> (future_pose [N, T, 4], failure_prob [N, T])
B and N are symbolic: any batch size runs without re-exporting. Frames and units as in `fdm_jax.plan`:
goal and poses in the robot's base frame at t0, m; commands (vx m/s, vy m/s, yaw rate rad/s).

    planner = fdm_jax.load_exported("planner.fdmx")
    mean = planner.init(batch=1)
    mean, command, info = planner.step(mean, observation, goal_xy, key_data)
"""

from __future__ import annotations

import dataclasses
import json
import pathlib
import zipfile

import jax
import numpy as np

FORMAT_VERSION = 1
SIDECAR, PLANNER_FILE, PREDICT_FILE = "export.json", "planner.jax", "predict.jax"


@dataclasses.dataclass(frozen=True)
class ExportedPlanner:
    """An exported planner and model (module docstring). meta: the sidecar's content."""

    meta: dict
    planner: jax.export.Exported
    model: jax.export.Exported

    def init(self, batch: int = 1) -> np.ndarray:
        """The planner state before the first call, mean [batch, T, 3]: standing still."""
        mean = np.asarray(self.meta["planner"]["initial_mean"], np.float32)
        return np.broadcast_to(mean, (batch,) + mean.shape).copy()

    def step(self, mean, observation: dict, goal_xy, key_data):
        """One planning call for B robots; shapes in the module docstring. Returns (mean, command, info)."""
        fields = self.meta["planner"]["observation"]
        missing = sorted(set(fields) - set(observation))
        if missing:
            raise ValueError(f"observation lacks fields {missing}; the exported planner needs {sorted(fields)}")
        inputs = {name: np.asarray(observation[name], np.float32) for name in fields}
        return self.planner.call(np.asarray(mean, np.float32), inputs, np.asarray(goal_xy, np.float32),
                                 np.asarray(key_data, np.uint32))

    def predict(self, windows: dict):
        """The model's forecast of N windows: (future_pose [N, T, 4], failure_prob [N, T])."""
        fields = self.meta["predict"]["inputs"]
        return self.model.call({name: np.asarray(windows[name], np.float32) for name in fields})


def load_exported(path) -> ExportedPlanner:
    """Reads a file written by `python -m fdm_jax export`; raises ValueError naming the file if it is not one."""
    path = pathlib.Path(path)
    try:
        with zipfile.ZipFile(path) as archive:
            meta = json.loads(archive.read(SIDECAR))
            planner, model = archive.read(PLANNER_FILE), archive.read(PREDICT_FILE)
    except FileNotFoundError:
        raise FileNotFoundError(f"{path} does not exist; write it with `python -m fdm_jax export --run RUN --out {path}`")
    except (zipfile.BadZipFile, KeyError, json.JSONDecodeError) as err:
        raise ValueError(f"{path} is not an exported planner ({err}); write it with `python -m fdm_jax export`") from err
    if meta.get("format") != FORMAT_VERSION:
        raise ValueError(f"{path} has export format {meta.get('format')!r}; this fdm_jax reads format {FORMAT_VERSION}")
    return ExportedPlanner(meta, jax.export.deserialize(bytearray(planner)), jax.export.deserialize(bytearray(model)))
