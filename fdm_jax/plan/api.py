"""The planner's public API: the jitted MPPI planner over a planning model (`fdm_jax.plan.model`).

    planner = make_planner(model, MPPIConfig())     # a PlanningModel or a run from fdm_jax.load_model
    state = planner.init()                          # planner.init(batch=B) for a batch of B robots
    state, command, info = planner(state, observation, goal_xy, jax.random.key(0))

The planner is a `fdm_jax.exported.Planner`: its arguments, results and handling of NaN input are those
of the exported planner (`python -m fdm_jax export`, `fdm_jax.load_exported`), which runs the same step.
"""

from __future__ import annotations

import functools

import jax
import numpy as np

from fdm_jax.exported import BatchedStep, Planner, observation_inputs
from fdm_jax.plan import mppi
from fdm_jax.plan.model import PlanningModel, planning_model


def _check_finite(name: str, value) -> None:
    """Raises on NaN or inf where the value is concrete (inside jit/vmap it is a tracer and cannot be read).
    numpy, not jnp: a constant captured by a jitted caller stays concrete, while a jnp operation on it
    would be traced."""
    if not isinstance(value, jax.core.Tracer) and not np.all(np.isfinite(np.asarray(value, np.float64))):
        raise ValueError(f"{name} contains NaN or inf; pass finite values (check the sensor)")


def select_inputs(model: PlanningModel, observation, batch: tuple[int, ...]) -> dict:
    """The model's input fields of an observation for a rollout outside the planner, checked: present,
    per-robot shape and, where concrete, finite (the planner instead plans a NaN observation to the stop
    command and flags it in info.valid).

    Args:
      observation: mapping of field name -> array [*batch, *per-robot shape]; other fields are ignored.
      batch: () for one robot or (B,).

    Returns:
      dict with exactly the fields in `model.inputs`, float32.
    """
    selected = observation_inputs(model.inputs, observation, batch, model.name)
    for name in selected:
        _check_finite(f"observation[{name!r}]", observation[name])
    return selected


def batched_step(model: PlanningModel, config: mppi.MPPIConfig) -> BatchedStep:
    """`mppi.plan_step` over a batch of robots, the model's params its first argument (shared by the batch):
    the program `make_planner` jits and `python -m fdm_jax export` exports."""
    return jax.vmap(functools.partial(mppi.plan_step, model, config), in_axes=(None, 0, 0, 0, 0))


def make_planner(model, config: mppi.MPPIConfig = mppi.MPPIConfig()) -> Planner:
    """A jitted MPPI planner for `model`, a `PlanningModel` or a trained run from `fdm_jax.load_model`."""
    if hasattr(model, "family") and hasattr(model, "module"):
        model = planning_model(model)
    if not isinstance(model, PlanningModel):
        raise ValueError(
            f"make_planner needs a PlanningModel (encode, forecast, params), got {type(model).__name__}; "
            "wrap a trained FDM with planning_model_from_fdm or use constant_velocity_model()"
        )
    return Planner(batched_step(model, config), model.params, model.inputs, mppi.initial_mean(config), model.name)
