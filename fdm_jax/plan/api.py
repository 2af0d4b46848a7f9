"""The planner's public API and the planning-model protocol it runs on.

A planning model is two pure functions over its parameters (`PlanningModel`):

    encode(params, observation) -> encoding
        observation: one robot's input fields, e.g. history_state [10, 6], history_proprio [10, P],
        height_scan [60, 46], lidar [360] (a dataset window's fields without the batch axis);
        encoding: any pytree, computed once per planner call.
    forecast(params, encoding, commands [K, 10, 3]) -> (future_pose [K, 10, 4], failure_prob [K, 10])
        commands: (vx m/s, vy m/s, yaw rate rad/s), each held 0.5 s; future_pose: (x, y, sin yaw, cos yaw)
        at the end of each step in the robot frame at t0; failure_prob in [0, 1]. The one encoding is
        broadcast over the K candidates, which is what makes thousands of candidates affordable.

Models provided here: `constant_velocity_model` (no observation, never fails), `planning_model_from_fdm`
(the learned FDM); `fdm_jax.plan.heuristic.heuristic_model` (constant velocity on a height-scan
traversability map).

    planner = make_planner(model, MPPIConfig())
    state = planner.init(key)                       # a batch of keys [B] gives a batch of B planners
    state, command, info = planner(state, observation, goal_xy, key)
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any, Callable, Mapping

import jax
import jax.numpy as jnp

from fdm_jax.models.integrate import PREDICTION_DT_S, integrate_velocities
from fdm_jax.plan import mppi


@dataclasses.dataclass(frozen=True, eq=False)
class PlanningModel:
    """A forward dynamics model as the planner sees it (protocol in the module docstring).

    encode: (params, observation dict) -> encoding pytree, for one robot.
    forecast: (params, encoding, commands [K, T, 3]) -> (pose [K, T, 4], failure_prob [K, T]).
    params: the parameters both receive (any pytree; None for models without any).
    inputs: the observation fields encode reads, with their per-robot shapes; the planner checks them.
    name: for messages and benchmark reports.
    """

    encode: Callable[[Any, Mapping[str, jnp.ndarray]], Any]
    forecast: Callable[[Any, Any, jnp.ndarray], tuple[jnp.ndarray, jnp.ndarray]]
    params: Any = None
    inputs: Mapping[str, tuple[int, ...]] = dataclasses.field(default_factory=dict)
    name: str = "model"


def constant_velocity_model(dt_s: float = PREDICTION_DT_S) -> PlanningModel:
    """Perfect command tracking (the shared SE(2) integration with zero correction), failure_prob = 0."""

    def encode(params, observation):
        return ()

    def forecast(params, encoding, commands):
        return integrate_velocities(commands, dt_s), jnp.zeros(commands.shape[:-1], commands.dtype)

    return PlanningModel(encode=encode, forecast=forecast, name="constant_velocity")


def planning_model_from_fdm(module, variables, normalizer) -> PlanningModel:
    """Wraps the learned FDM (`fdm_jax.models.fdm.FDM`) in the planning protocol.

    Args:
      module: an `FDM` linen module (its `spec` gives the input shapes).
      variables: its Flax variables ({"params": ...}).
      normalizer: `FDMNormalizer` of its training data.

    The encoding is the module's observation encoding [1, E]; its forecast GRU projects that static part of
    its input once and adds it to every candidate's per-step action projection.
    """
    # Imported here: the planner needs Flax models only when one is plugged in.
    from fdm_jax.models.fdm import FDM, normalize_history

    spec = module.spec

    def encode(params, observation):
        variables, norm = params
        history_state, history_proprio = normalize_history(
            observation["history_state"][None], observation["history_proprio"][None], norm
        )
        return module.apply(
            variables, history_state, history_proprio, observation["height_scan"][None],
            method=FDM.encode_observation,
        )

    def forecast(params, encoding, commands):
        variables, _ = params
        outputs = module.apply(variables, encoding, commands, method=FDM.forecast)
        return outputs.pose, jax.nn.sigmoid(outputs.failure_logit)

    inputs = {
        "history_state": (spec.history_len, spec.state_dim),
        "history_proprio": (spec.history_len, spec.proprio_dim),
        "height_scan": tuple(spec.scan_shape),
    }
    return PlanningModel(encode, forecast, params=(variables, normalizer), inputs=inputs, name="fdm")


def planning_model_from_kim(module, variables, input_shapes: dict) -> PlanningModel:
    """Wraps the Kim et al. baseline (`fdm_jax.models.kim.KimFDM`) in the planning protocol.

    input_shapes: its per-window input shapes (`TrainedModel.input_shapes`). The encoding is the LSTM cell
    state [1, 100], shared by every candidate; poses carry no yaw (the model predicts none).
    """
    from fdm_jax.models.kim import KimFDM, kim_observation, predictions

    def encode(variables, observation):
        flat = kim_observation(observation["history_state"][None], observation["history_base_vel"][None],
                               observation["lidar"][None])
        return module.apply(variables, flat, method=KimFDM.encode_observation)

    def forecast(variables, cell, commands):
        return predictions(module.apply(variables, cell, commands, method=KimFDM.forecast))

    inputs = {name: tuple(input_shapes[name]) for name in ("history_state", "history_base_vel", "lidar")}
    return PlanningModel(encode, forecast, params=variables, inputs=inputs, name="kim")


def planning_model(trained) -> PlanningModel:
    """The planning model of a trained run (`fdm_jax.load_model(RUN_DIR)`), by its model family."""
    if trained.family.name == "fdm":
        return planning_model_from_fdm(trained.module, trained.variables, trained.normalizer)
    if trained.family.name == "kim":
        return planning_model_from_kim(trained.module, trained.variables, trained.input_shapes)
    raise ValueError(f"no planning adapter for model family {trained.family.name!r} (known: fdm, kim)")


def _is_traced(x) -> bool:
    return isinstance(x, jax.core.Tracer)


def _check_finite(name: str, value) -> None:
    """Raises on NaN or inf where the value is concrete (inside jit/vmap it is a tracer and cannot be read)."""
    if not _is_traced(value) and not bool(jnp.all(jnp.isfinite(value))):
        raise ValueError(f"{name} contains NaN or inf; pass finite values (check the sensor or goal source)")


def check_goal(goal_xy) -> tuple[int, ...]:
    """Validates a goal (x, y) m in the robot frame, [2] or [B, 2]; returns the batch shape () or (B,)."""
    shape = jnp.shape(goal_xy)
    if len(shape) not in (1, 2) or shape[-1] != 2:
        raise ValueError(
            f"goal has shape {shape}; give (x, y) in the robot frame: shape (2,) for one robot or (B, 2) for B"
        )
    _check_finite("goal", goal_xy)
    return tuple(shape[:-1])


def select_inputs(model: PlanningModel, observation, batch: tuple[int, ...]) -> dict:
    """The model's input fields of an observation, checked: present, per-robot shape, finite.

    Args:
      observation: mapping of field name -> array [*batch, *per-robot shape]; other fields are ignored.
      batch: () for one robot or (B,).

    Returns:
      dict with exactly the fields in `model.inputs`.
    """
    if not isinstance(observation, Mapping):
        raise ValueError(
            f"observation must be a dict of arrays (fields {sorted(model.inputs)}), got {type(observation).__name__}"
        )
    selected = {}
    for name, per_robot in model.inputs.items():
        if name not in observation:
            raise ValueError(
                f"observation has no field {name!r}; the {model.name} planner needs {sorted(model.inputs)}"
            )
        value = observation[name]
        expected = batch + tuple(per_robot)
        if tuple(jnp.shape(value)) != expected:
            raise ValueError(
                f"observation[{name!r}] has shape {tuple(jnp.shape(value))}, expected {expected} "
                f"({'one robot' if not batch else f'a batch of {batch[0]}, as the goal'}; "
                f"per robot {tuple(per_robot)})"
            )
        _check_finite(f"observation[{name!r}]", value)
        selected[name] = jnp.asarray(value)
    return selected


def _key_batch_shape(key: jax.Array) -> tuple[int, ...]:
    """Batch shape of a typed key array (shape) or of raw uint32 keys (shape without the last axis)."""
    if jnp.issubdtype(key.dtype, jax.dtypes.prng_key):
        return tuple(key.shape)
    return tuple(key.shape[:-1])


class Planner:
    """A jitted MPPI planner over one planning model (see the module docstring); build with `make_planner`."""

    def __init__(self, model: PlanningModel, config: mppi.MPPIConfig):
        self.model = model
        self.config = config
        step = functools.partial(mppi.plan_step, model, config)
        self._step = jax.jit(step)
        self._batched_step = jax.jit(jax.vmap(step, in_axes=(None, 0, 0, 0, 0)))

    def init(self, key: jax.Array) -> mppi.PlannerState:
        """The state before the first call: standing still.

        key: one PRNG key, or keys [B] for a batch of B robots (the state gets their batch shape; the
        starting plan itself is not random).
        """
        batch = _key_batch_shape(key)
        mean = mppi.initial_mean(self.config)
        return mppi.PlannerState(mean=jnp.broadcast_to(mean, batch + mean.shape))

    def __call__(
        self, state: mppi.PlannerState, observation, goal_xy, key: jax.Array
    ) -> tuple[mppi.PlannerState, jnp.ndarray, mppi.PlanInfo]:
        """One planning call for one robot or a batch.

        Args:
          state: from `init` or the previous call; mean [*batch, T, 3].
          observation: dict of input fields [*batch, ...] (extra fields are ignored).
          goal_xy: [*batch, 2] goal (x, y), m, robot frame; batch () or (B,).
          key: one PRNG key (split over the batch).

        Returns:
          (state, command [*batch, 3] (vx, vy, yaw rate) to execute now, PlanInfo with [*batch, ...] fields).
        """
        batch = check_goal(goal_xy)
        inputs = select_inputs(self.model, observation, batch)
        expected_mean = batch + (self.config.horizon, 3)
        if tuple(jnp.shape(state.mean)) != expected_mean:
            raise ValueError(
                f"planner state mean has shape {tuple(jnp.shape(state.mean))}, expected {expected_mean}; "
                "create it with planner.init(key) (keys [B] for a batch of B)"
            )
        goal_xy = jnp.asarray(goal_xy, jnp.float32)
        if not batch:
            return self._step(self.model.params, state, inputs, goal_xy, key)
        return self._batched_step(self.model.params, state, inputs, goal_xy, jax.random.split(key, batch[0]))


def make_planner(model, config: mppi.MPPIConfig = mppi.MPPIConfig()) -> Planner:
    """A jitted MPPI planner for `model`, a `PlanningModel` or a trained run from `fdm_jax.load_model`."""
    if hasattr(model, "family") and hasattr(model, "module"):
        model = planning_model(model)
    if not isinstance(model, PlanningModel):
        raise ValueError(
            f"make_planner needs a PlanningModel (encode, forecast, params), got {type(model).__name__}; "
            "wrap a trained FDM with planning_model_from_fdm or use constant_velocity_model()"
        )
    return Planner(model, config)
