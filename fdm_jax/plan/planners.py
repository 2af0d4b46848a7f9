"""The benchmark's planners by name: a planning model and its MPPI settings, from a trained run or built in."""

from __future__ import annotations

import dataclasses
import pathlib

from fdm_jax.models.runs import load_model
from fdm_jax.plan import mppi
from fdm_jax.plan.heuristic import heuristic_mppi_config, heuristic_model
from fdm_jax.plan.model import PlanningModel, planning_model

PLANNERS = ("fdm", "kim", "heuristic")


def kim_mppi_config(base: mppi.MPPIConfig) -> mppi.MPPIConfig:
    """The paper's tuning for the Kim et al. baseline (appendix): half the population, a tenth of the risk
    weight, because its conservative collision predictions block narrow passages otherwise."""
    return dataclasses.replace(base, population=base.population // 2,
                               rewards=dataclasses.replace(base.rewards, risk_weight=base.rewards.risk_weight / 10))


def without_risk(cfg: mppi.MPPIConfig) -> mppi.MPPIConfig:
    """The risk-term ablation: lambda_risk = 0 (which also zeroes the neighbour term built on it)."""
    return dataclasses.replace(cfg, rewards=dataclasses.replace(cfg.rewards, risk_weight=0.0))


def load_planner(planner: str, run: pathlib.Path | None,
                 platform: str | None = None) -> tuple[PlanningModel, mppi.MPPIConfig, str]:
    """(planning model, MPPI config, platform) of a benchmark planner.

    heuristic: the constant-velocity traversability baseline on `platform` (default quadruped); fdm, kim:
    the model of the training run `run` on the platform it was trained for (`platform`, if given, must
    match it).
    """
    if planner == "heuristic":
        platform = platform or "quadruped"
        return heuristic_model(), heuristic_mppi_config(mppi.MPPIConfig.for_platform(platform)), platform
    trained = load_model(run)
    if trained.family.name != planner:
        raise ValueError(f"--run {run} holds a {trained.family.name!r} model, not {planner!r}; "
                         f"pass --planner {trained.family.name} or a run of the {planner} model")
    if platform is not None and trained.platform != platform:
        raise ValueError(f"--run {run} was trained on platform {trained.platform!r}, not --platform {platform!r}")
    platform = trained.platform
    base = mppi.MPPIConfig.for_platform(platform)
    return planning_model(trained), (base if planner == "fdm" else kim_mppi_config(base)), platform
