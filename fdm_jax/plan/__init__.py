"""Planning: a jit-compiled MPPI planner over any planning model (learned FDM, constant velocity, heuristic),
the closed loop with simulated robots, the navigation benchmark and planner-driven collection.

May import: core, terrain, robots, sim, data, models. Never train or eval.
"""

from fdm_jax.plan.api import Planner, make_planner
from fdm_jax.plan.model import (
    PlanningModel,
    constant_velocity_model,
    planning_model,
    planning_model_from_fdm,
    planning_model_from_kim,
)
from fdm_jax.plan.mppi import MPPIConfig, PlanInfo, PlannerState
from fdm_jax.plan.rewards import RewardConfig

__all__ = [
    "MPPIConfig",
    "PlanInfo",
    "Planner",
    "PlannerState",
    "PlanningModel",
    "RewardConfig",
    "constant_velocity_model",
    "make_planner",
    "planning_model",
    "planning_model_from_fdm",
    "planning_model_from_kim",
]
