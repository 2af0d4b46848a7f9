"""The planning-model protocol the planner runs on, and the models that implement it.

A planning model is two pure functions over its parameters (`PlanningModel`):

    encode(params, observation) -> encoding
        observation: one robot's input fields, e.g. history_state [10, 5], history_proprio [10, P],
        height_scan [60, 46], lidar [360] (a dataset window's fields without the batch axis);
        encoding: any pytree, computed once per planner call.
    forecast(params, encoding, commands [K, 10, 3]) -> (future_pose [K, 10, 4], failure_prob [K, 10])
        commands: (vx m/s, vy m/s, yaw rate rad/s), each held 0.5 s; future_pose: (x, y, sin yaw, cos yaw)
        at the end of each step in the robot frame at t0; failure_prob in [0, 1]. The one encoding is
        broadcast over the K candidates, which is what makes thousands of candidates affordable.

Models provided here: `constant_velocity_model` (no observation, never fails), `planning_model_from_fdm`
(the learned FDM), `ensemble_planning_model` (the mean of a trained ensemble's members);
`fdm_jax.plan.heuristic.heuristic_model` (constant velocity on a height-scan traversability map).

The planner over them: `fdm_jax.plan.api.make_planner`.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable, Mapping

import jax
import jax.numpy as jnp

from fdm_jax.geometry import integrate_velocities
from fdm_jax.models.integrate import PREDICTION_DT_S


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


def ensemble_planning_model(member: PlanningModel) -> PlanningModel:
    """An ensemble's planning model from `member`, the planning model of one member whose params are all
    members' stacked on a leading axis [K, ...]: each member encodes and forecasts, and the planner sees their
    mean (`fdm_jax.models.runs.ensemble_mean`)."""
    from fdm_jax.models.runs import ensemble_mean

    def encode(params, observation):
        return jax.vmap(member.encode, in_axes=(0, None))(params, observation)

    def forecast(params, encoding, commands):
        return ensemble_mean(*jax.vmap(member.forecast, in_axes=(0, 0, None))(params, encoding, commands))

    return dataclasses.replace(member, encode=encode, forecast=forecast, name=f"{member.name}_ensemble")


def planning_model(trained) -> PlanningModel:
    """The planning model of a trained run (`fdm_jax.load_model(RUN_DIR)`), by its model family; an
    ensemble run's plans on its members' mean forecast."""
    if trained.family.name == "fdm":
        model = planning_model_from_fdm(trained.module, trained.variables, trained.normalizer)
    elif trained.family.name == "kim":
        model = planning_model_from_kim(trained.module, trained.variables, trained.input_shapes)
    else:
        raise ValueError(f"no planning adapter for model family {trained.family.name!r} (known: fdm, kim)")
    return ensemble_planning_model(model) if trained.members else model
