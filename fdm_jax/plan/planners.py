"""The benchmark's planners by name: a planning model, its MPPI settings and its replanning rate, from a
trained run (fdm, kim), built in (heuristic) or the simulator itself (oracle)."""

from __future__ import annotations

import dataclasses
import pathlib
from typing import Callable

from fdm_jax.models.runs import load_model, read_run_meta
from fdm_jax.plan import mppi
from fdm_jax.plan.heuristic import heuristic_mppi_config, heuristic_model
from fdm_jax.plan.model import PlanningModel, planning_model
from fdm_jax.plan.oracle import ORACLE_REPLAN_TICKS, SimulatorOracle, oracle_mppi_config
from fdm_jax.sim.rollout import Simulator

PLANNERS = ("fdm", "kim", "heuristic", "oracle")
LEARNED = ("fdm", "kim")


@dataclasses.dataclass(frozen=True)
class BenchmarkPlanner:
    """model and mppi: what plans; replan_ticks: control ticks between planning events (None: the
    benchmark's 10 Hz); on_decide: the hook `ClosedLoop` calls with the true states before each event (the
    oracle's), or None."""

    model: PlanningModel
    mppi: mppi.MPPIConfig
    replan_ticks: int | None = None
    on_decide: Callable | None = None


def kim_mppi_config(base: mppi.MPPIConfig) -> mppi.MPPIConfig:
    """The paper's tuning for the Kim et al. baseline (appendix): half the population, a tenth of the risk
    weight, because its conservative collision predictions block narrow passages otherwise."""
    return dataclasses.replace(base, population=base.population // 2,
                               rewards=dataclasses.replace(base.rewards, risk_weight=base.rewards.risk_weight / 10))


def learned_mppi_config(family: str, platform: str) -> mppi.MPPIConfig:
    """The benchmark's MPPI config of a trained model of `family` on `platform`: the paper's for the FDM,
    `kim_mppi_config` for Kim et al."""
    base = mppi.MPPIConfig.for_platform(platform)
    return base if family == "fdm" else kim_mppi_config(base)


def planning_config(base: mppi.MPPIConfig, *, population: int | None = None, iterations: int | None = None,
                    execute: str | None = None, unsafe_plan: str | None = None, path_weight: float = 0.0,
                    risk_threshold: float | None = None, risk_steps: int | None = None,
                    risk_grade: float = 0.0) -> mppi.MPPIConfig:
    """A planner's MPPI config `base` with a user's planning settings, the flags of `navigate` and `export`.

    population, iterations, execute, unsafe_plan, risk_threshold: None keeps base's. path_weight, risk_steps
    and risk_grade are set as given (`RewardConfig`); their defaults are the paper's: no per-step goal term,
    every step's risk, a flat risk cost.
    """
    def given(value, kept):
        return kept if value is None else value

    rewards = dataclasses.replace(base.rewards, path_weight=path_weight, risk_steps=risk_steps, risk_grade=risk_grade,
                                  risk_threshold=given(risk_threshold, base.rewards.risk_threshold))
    return dataclasses.replace(base, population=given(population, base.population),
                               iterations=given(iterations, base.iterations), execute=given(execute, base.execute),
                               unsafe_plan=given(unsafe_plan, base.unsafe_plan), rewards=rewards)


def without_risk(cfg: mppi.MPPIConfig) -> mppi.MPPIConfig:
    """The risk-term ablation: lambda_risk = 0 and no risk grade (which also zeroes the neighbour term built
    on them, and so the unsafe-plan rule, which needs a risk term)."""
    return dataclasses.replace(cfg, rewards=dataclasses.replace(cfg.rewards, risk_weight=0.0, risk_grade=0.0))


def planner_platform(planner: str, run: pathlib.Path | None, platform: str | None = None) -> str:
    """The platform a benchmark planner drives: a learned model's own (`platform`, if given, must match
    it); `platform` or the quadruped for the heuristic and the oracle."""
    if planner not in LEARNED:
        return platform or "quadruped"
    trained_for = read_run_meta(run)["platform"]
    if platform is not None and trained_for != platform:
        raise ValueError(f"--run {run} was trained on platform {trained_for!r}, not --platform {platform!r}")
    return trained_for


def load_planner(planner: str, run: pathlib.Path | None, sim: Simulator, oracle_perturbation_mps: float = 0.0,
                 seed: int = 0, oracle_clones: int = 1) -> BenchmarkPlanner:
    """The benchmark planner `planner` for the episodes of `sim` (its platform from `planner_platform`).

    heuristic: constant velocity on a traversability map; fdm, kim: the model of the training run `run`;
    oracle: MPPI over the simulator itself (`fdm_jax.plan.oracle`, oracle_clones clones per candidate pushed
    by oracle_perturbation_mps, seeded by seed), replanning every 0.5 s.
    """
    base = mppi.MPPIConfig.for_platform(sim.platform.name)
    if planner == "heuristic":
        return BenchmarkPlanner(heuristic_model(), heuristic_mppi_config(base))
    if planner == "oracle":
        oracle = SimulatorOracle(sim, oracle_perturbation_mps, seed, oracle_clones)
        return BenchmarkPlanner(oracle.planning_model(), oracle_mppi_config(base), ORACLE_REPLAN_TICKS,
                                oracle.set_truth)
    trained = load_model(run, platform=sim.platform.name)
    if trained.family.name != planner:
        raise ValueError(f"--run {run} holds a {trained.family.name!r} model, not {planner!r}; "
                         f"pass --planner {trained.family.name} or a run of the {planner} model")
    return BenchmarkPlanner(planning_model(trained), learned_mppi_config(planner, sim.platform.name))
