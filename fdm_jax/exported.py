"""The planner protocol with JAX alone (no flax, no training code), and the exported planner it runs.

Every planner is a `Planner` and is called the same way, the jitted one of `fdm_jax.make_planner` and
the exported one of `fdm_jax.load_exported` (a file written by `python -m fdm_jax export`):

    state = planner.init()                        # one robot; planner.init(batch=B) for B robots
    state, command, info = planner(state, observation, goal_xy, key)

observation: {field: [*batch, *shape]} with the fields and per-robot shapes of `planner.inputs` (other
fields are ignored); goal_xy [*batch, 2] (x, y), m, robot frame; key: one typed PRNG key
(`jax.random.key(seed)`), split over the batch; batch () or (B,). command [*batch, 3] (vx m/s, vy m/s,
yaw rate rad/s) to execute now; state: `PlannerState`; info: `PlanInfo`. An observation or goal holding
NaN or inf (a sensor dropout) gives the stop command, keeps the state and sets info.valid False (the
same eagerly, under jit and from a file: nothing raises where a traced call could not). Frames and
units as in `fdm_jax.plan`: goal and poses in the robot's base frame at t0.

The exported file is a zip archive of
    export.json     the sidecar: input and output names, shapes and dtypes, platforms, the MPPI config
                    and its planning settings (planner.settings, replan_hz: the rate to call the planner
                    at), the run it came from, the jax version that wrote it
    planner.jax     the planner step, serialized `jax.export` (StableHLO), for a batch of B robots:
                    (PlannerState [B], observation {field: [B, ...]}, goal_xy [B, 2], keys [B])
                      -> (PlannerState [B], command [B, 3], PlanInfo [B, ...])
    predict.jax     the model's predict: windows {field: [N, ...]} -> (future_pose [N, T, 4], failure_prob [N, T])
B and N are symbolic: any batch size runs without re-exporting. Besides the protocol, an exported
planner predicts with the model alone: `pose, failure_prob = planner.predict(windows)`.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import operator
import pathlib
import zipfile
from typing import Any, Callable, Mapping

import jax
import jax.numpy as jnp
import numpy as np

FORMAT_VERSION = 2
SIDECAR, PLANNER_FILE, PREDICT_FILE = "export.json", "planner.jax", "predict.jax"


def _array_pytree(cls):
    """A frozen dataclass of arrays as a JAX pytree that `jax.export` programs can take and return (its
    serialized name is what a file records, so it names the class, not the module it lives in)."""
    cls = jax.tree_util.register_dataclass(dataclasses.dataclass(frozen=True)(cls))
    return jax.export.register_pytree_node_serialization(
        cls, serialized_name=f"fdm_jax.{cls.__name__}", serialize_auxdata=lambda aux: b"",
        deserialize_auxdata=lambda data: ())


@_array_pytree
class PlannerState:
    """What a planner carries between calls: mean [*batch, T, 3], the command sequence it starts from."""

    mean: jax.Array


@_array_pytree
class Rewards:
    """Per-candidate terms [K] (costs are >= 0) and their total, reward = -(sum of the costs)."""

    reward: jax.Array
    pose_cost: jax.Array
    risk_cost: jax.Array
    neighbour_cost: jax.Array


@_array_pytree
class PlanInfo:
    """The last iteration's population, for plotting and diagnostics (K candidates, T steps; a batched
    call adds the batch axis in front of every field).

    commands [K, T, 3]; pose [K, T, 4] predicted (x, y, sin, cos), robot frame at t0; failure_prob [K, T];
    rewards: Rewards with [K] fields; weights [K] (sum to 1); plan [T, 3] the executed sequence; valid []
    false if the observation or goal held NaN or inf (the command is then the stop command).
    """

    commands: jax.Array
    pose: jax.Array
    failure_prob: jax.Array
    rewards: Rewards
    weights: jax.Array
    plan: jax.Array
    valid: jax.Array


# A batched planner step: (params, PlannerState [B], observation {field: [B, ...]}, goal_xy [B, 2], keys [B])
# -> (PlannerState [B], command [B, 3], PlanInfo [B, ...]).
BatchedStep = Callable[[Any, PlannerState, dict, jax.Array, jax.Array], tuple[PlannerState, jax.Array, PlanInfo]]


def _is_traced(tree) -> bool:
    return any(isinstance(leaf, jax.core.Tracer) for leaf in jax.tree_util.tree_leaves(tree))


def _is_typed_key(x) -> bool:
    dtype = getattr(x, "dtype", None)
    return dtype is not None and jnp.issubdtype(dtype, jax.dtypes.prng_key)


def check_key(key) -> jax.Array:
    """The one PRNG key of a planner call, checked: a typed key of shape ()."""
    if _is_typed_key(key):
        if jnp.shape(key) != ():
            raise ValueError(f"key has shape {jnp.shape(key)}; pass one key, jax.random.key(seed): the planner "
                             "splits it over the robots of a batch")
        return key
    if getattr(key, "dtype", None) == np.uint32:
        raise ValueError(f"key is raw key data (uint32, shape {jnp.shape(key)}); pass a typed key: "
                         "jax.random.key(seed), or jax.random.wrap_key_data(data) for data you already have")
    raise ValueError(f"key must be a PRNG key, got {type(key).__name__}; pass jax.random.key(seed)")


def check_goal(goal_xy) -> tuple[int, ...]:
    """Validates a goal (x, y) m in the robot frame, [2] or [B, 2]; returns the batch shape () or (B,)."""
    shape = jnp.shape(goal_xy)
    if len(shape) not in (1, 2) or shape[-1] != 2:
        raise ValueError(
            f"goal has shape {shape}; give (x, y) in the robot frame: shape (2,) for one robot or (B, 2) for B"
        )
    return tuple(shape[:-1])


def observation_inputs(fields: Mapping[str, tuple[int, ...]], observation, batch: tuple[int, ...],
                       name: str) -> dict:
    """The input fields of an observation, checked (present, per-robot shape) and as float32.

    Args:
      fields: {field: per-robot shape} a planner reads; name: the planner's, for messages.
      observation: mapping of field name -> array [*batch, *per-robot shape]; other fields are ignored.
      batch: () for one robot or (B,).

    Returns:
      dict with exactly `fields`.
    """
    if not isinstance(observation, Mapping):
        raise ValueError(
            f"observation must be a dict of arrays (fields {sorted(fields)}), got {type(observation).__name__}"
        )
    selected = {}
    for field, per_robot in fields.items():
        if field not in observation:
            raise ValueError(f"observation has no field {field!r}; the {name} planner needs {sorted(fields)}")
        value = observation[field]
        expected = batch + tuple(per_robot)
        if tuple(jnp.shape(value)) != expected:
            raise ValueError(
                f"observation[{field!r}] has shape {tuple(jnp.shape(value))}, expected {expected} "
                f"({'one robot' if not batch else f'a batch of {batch[0]}, as the goal'}; "
                f"per robot {tuple(per_robot)})"
            )
        selected[field] = jnp.asarray(value, jnp.float32)  # integer sensor data plans as its float value
    return selected


def _check_state(state, batch: tuple[int, ...], horizon: int) -> None:
    expected = batch + (horizon, 3)
    shape = tuple(jnp.shape(state.mean)) if isinstance(state, PlannerState) else None
    if shape != expected:
        got = f"mean of shape {shape}" if shape is not None else type(state).__name__
        raise ValueError(f"planner state is {got}, expected a PlannerState with mean {expected}; create it with "
                         "planner.init() (planner.init(batch=B) for a batch of B)")


def _batch_shape(batch) -> tuple[int, ...]:
    """() for batch None (one robot), else (B,) for a positive integer B."""
    if batch is None:
        return ()
    if _is_typed_key(batch):
        raise ValueError("init takes no key (the first plan is not random): planner.init() for one robot, "
                         "planner.init(batch=B) for B")
    try:
        size = operator.index(batch)
    except TypeError:
        size = None
    if size is None or isinstance(batch, bool) or size < 1:
        raise ValueError(f"batch must be None (one robot) or a positive int, got {batch!r}")
    return (size,)


def _plan(step: BatchedStep, params, state: PlannerState, observation: dict, goal_xy: jax.Array, key: jax.Array):
    """`step` for one robot (goal [2]: run as a batch of one with the key as it is) or for a batch (goal
    [B, 2]: the key split over the robots). Jitted: the batch axis is added and dropped inside the program."""
    if goal_xy.ndim == 2:
        return step(params, state, observation, goal_xy, jax.random.split(key, goal_xy.shape[0]))
    state, command, info = step(params, *jax.tree_util.tree_map(lambda x: x[None], (state, observation, goal_xy, key)))
    return jax.tree_util.tree_map(lambda x: x[0], (state, command, info))


def _device_of(params) -> jax.Device:
    arrays = [leaf for leaf in jax.tree_util.tree_leaves(params) if isinstance(leaf, jax.Array)]
    return min(arrays[0].devices(), key=lambda d: d.id) if arrays else jax.devices()[0]


class Planner:
    """A planner for one robot or a batch over a batched step program (the protocol: module docstring).

    Build one with `fdm_jax.make_planner` (the jitted MPPI planner of a model) or `load_exported`.
    Everything a call takes and returns is placed on the planner's device (that of the step's params,
    else JAX's default), so that states, keys and goals fresh from the host or returned by an earlier
    call all hit the one compiled program.
    """

    def __init__(self, step: BatchedStep, params, inputs: Mapping[str, tuple[int, ...]], initial_mean,
                 name: str):
        """step: the batched step (`BatchedStep`); params: its first argument; inputs: {field: per-robot
        shape} it reads; initial_mean [T, 3]: the state before the first call (standing still); name:
        for messages."""
        self.inputs = {field: tuple(shape) for field, shape in inputs.items()}
        self.name = name
        self.device = _device_of(params)
        self._params = jax.device_put(params, self.device)
        self._initial_mean = np.asarray(initial_mean, np.float32)
        self._call = jax.jit(functools.partial(_plan, step))

    @property
    def horizon(self) -> int:
        """T, the steps of a plan."""
        return self._initial_mean.shape[0]

    def init(self, batch: int | None = None) -> PlannerState:
        """The state before the first call, standing still: mean [T, 3] for one robot (batch None) or
        [B, T, 3] for a batch of B."""
        shape = _batch_shape(batch) + self._initial_mean.shape
        return PlannerState(mean=jax.device_put(np.broadcast_to(self._initial_mean, shape), self.device))

    def __call__(self, state: PlannerState, observation, goal_xy, key: jax.Array
                 ) -> tuple[PlannerState, jax.Array, PlanInfo]:
        """One planning call for one robot or a batch; arguments and results in the module docstring."""
        batch = check_goal(goal_xy)
        inputs = observation_inputs(self.inputs, observation, batch, self.name)
        _check_state(state, batch, self.horizon)
        args = (state, inputs, jnp.asarray(goal_xy, jnp.float32), check_key(key))
        if not _is_traced(args):  # inside a caller's jit or vmap that caller places its arrays
            args = jax.device_put(args, self.device)
        return self._call(self._params, *args)


class ExportedPlanner(Planner):
    """The planner and model of a file written by `python -m fdm_jax export` (module docstring).
    meta: the sidecar's content."""

    def __init__(self, meta: dict, step: jax.export.Exported, predict: jax.export.Exported):
        planner = meta["planner"]
        # The weights are constants of the exported step: it takes no params.
        super().__init__(lambda params, *args: step.call(*args), None,
                         {field: shape[1:] for field, shape in planner["observation"].items()},
                         planner["initial_mean"], f"exported {meta['family']}")
        self.meta = meta
        self._predict = predict

    def predict(self, windows: dict):
        """The model's forecast of N windows: (future_pose [N, T, 4], failure_prob [N, T])."""
        fields = self.meta["predict"]["inputs"]
        return self._predict.call({name: np.asarray(windows[name], np.float32) for name in fields})


def load_exported(path) -> ExportedPlanner:
    """Reads a file written by `python -m fdm_jax export`; raises ValueError naming the file if it is not one."""
    path = pathlib.Path(path)
    if path.is_dir():
        hint = (f"`python -m fdm_jax export --run {path} --out planner.fdmx` writes one from this training run"
                if (path / "run.json").exists() else "pass the .fdmx file itself")
        raise IsADirectoryError(f"{path} is a directory, not an exported planner: {hint}")
    try:
        with zipfile.ZipFile(path) as archive:
            meta = json.loads(archive.read(SIDECAR))
            planner, model = archive.read(PLANNER_FILE), archive.read(PREDICT_FILE)
    except FileNotFoundError:
        raise FileNotFoundError(f"{path} does not exist; write it with `python -m fdm_jax export --run RUN --out {path}`")
    except (zipfile.BadZipFile, KeyError, json.JSONDecodeError) as err:
        raise ValueError(f"{path} is not an exported planner ({err}); write it with `python -m fdm_jax export`") from err
    if meta.get("format") != FORMAT_VERSION:
        raise ValueError(f"{path} has export format {meta.get('format')!r}; this fdm_jax reads format "
                         f"{FORMAT_VERSION} (export the run again)")
    return ExportedPlanner(meta, jax.export.deserialize(bytearray(planner)), jax.export.deserialize(bytearray(model)))
