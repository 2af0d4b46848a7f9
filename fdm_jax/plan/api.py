"""The planner's public API: a jitted MPPI planner over a planning model (`fdm_jax.plan.model`).

    planner = make_planner(model, MPPIConfig())     # a PlanningModel or a run from fdm_jax.load_model
    state = planner.init(key)                       # a batch of keys [B] gives a batch of B planners
    state, command, info = planner(state, observation, goal_xy, key)
"""

from __future__ import annotations

import functools
from typing import Mapping

import jax
import jax.numpy as jnp
import numpy as np

from fdm_jax.plan import mppi
from fdm_jax.plan.model import PlanningModel, planning_model


def _is_traced(x) -> bool:
    return isinstance(x, jax.core.Tracer)


def _check_finite(name: str, value) -> None:
    """Raises on NaN or inf where the value is concrete (inside jit/vmap it is a tracer and cannot be read;
    the planner's info.valid flags it there). numpy, not jnp: a constant captured by a jitted caller stays
    concrete, while a jnp operation on it would be traced."""
    if not _is_traced(value) and not np.all(np.isfinite(np.asarray(value, np.float64))):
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
        selected[name] = jnp.asarray(value, jnp.float32)  # integer sensor data plans as its float value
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
