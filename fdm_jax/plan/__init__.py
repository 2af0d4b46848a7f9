"""Planning: a jit-compiled MPPI planner over any planning model (learned FDM, constant velocity, heuristic)."""

from fdm_jax.plan.api import (
    Planner,
    PlanningModel,
    constant_velocity_model,
    make_planner,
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
