"""Planner-driven training data (the paper's later rounds): envs driven by MPPI towards random goals.

Composed above collection: `collection_rollout` hands `fdm_jax.data.collect.collect_main` a rollout that
drives a share of each batch's envs with the planner of a trained run and the rest with random commands.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

from fdm_jax.data import collect
from fdm_jax.data.commands import RESPAWNS_PER_ENV_S
from fdm_jax.keys import check_key
from fdm_jax.models.runs import load_model
from fdm_jax.plan import mppi
from fdm_jax.plan.closed_loop import (ClosedLoop, GoalSampler, initial_policy_state, planning_policy,
                                     restarted_policy_state)
from fdm_jax.plan.model import PlanningModel, planning_model
from fdm_jax.sim import env as env_lib
from fdm_jax.sim import rollout
from fdm_jax.terrain.grid import World


@functools.lru_cache(maxsize=4)
def _data_loop(sim, model, cfg, goals, replan_ticks) -> ClosedLoop:
    """One loop (compiled once) per simulator, model and settings, shared by all collection batches."""
    return ClosedLoop(sim, planning_policy(model, cfg, goals=goals), replan_ticks)


def planner_commands_rollout(sim: rollout.Simulator, model: PlanningModel, cfg: mppi.MPPIConfig, key: jax.Array,
                             n_envs: int, seconds: float, goals: GoalSampler = GoalSampler(),
                             replan_ticks: int = rollout.COMMAND_HOLD_TICKS,
                             progress: Callable[[int], None] | None = None,
                             respawn: bool = True) -> dict[str, np.ndarray]:
    """Envs spawned on traversable cells, driven by the planner towards random goals (redrawn on arrival).
    With respawn, an env that fails or leaves the world restarts at a new spawn point with a new goal.

    Returns the records dict of `Simulator.run` ([N, T, ...], T = seconds / 0.02 + 1), so collection
    windows it the same way. The default replans once per command hold (0.5 s), so every window's command
    step is exactly the command the robot executed.
    """
    n_ticks = int(round(seconds / env_lib.CONTROL_DT))
    spawn_key, goal_key, plan_key, respawn_key = jax.random.split(check_key(key), 4)
    qpos, qvel = sim.spawn(int(jax.random.randint(spawn_key, (), 0, 2**31 - 1)), n_envs)
    start_xy = jnp.asarray(qpos[:, :2], jnp.float32)
    goal_world = jax.vmap(goals.draw)(jax.random.split(goal_key, n_envs), start_xy)
    loop = _data_loop(sim, model, cfg, goals, replan_ticks)
    state = initial_policy_state(cfg, np.asarray(goal_world))
    pool = None
    if respawn:
        per_env = max(1, int(np.ceil(RESPAWNS_PER_ENV_S * seconds)))
        pool = sim.spawn_pool(int(jax.random.randint(respawn_key, (), 0, 2**31 - 1)), n_envs, per_env)
    return loop.run(qpos, qvel, model.params, state, jax.random.split(plan_key, n_envs), n_ticks,
                    progress=progress, respawn=pool,
                    fresh_state=None if pool is None else restarted_policy_state(cfg, n_envs)).records


def collection_rollout(args: collect.CollectArgs, world: World) -> collect.SimulateFn:
    """The rollout of every batch of a collection: random commands, or with args.planner_share > 0 that
    share of each batch's envs driven by MPPI with the model of args.planner_run (its last checkpoint).

    One Simulator (compiled once) serves all batches.
    """
    simulator = collect.simulator_for(args, world)
    random_commands = collect.random_rollout(simulator, args.respawn)
    if args.planner_share <= 0:
        return random_commands
    model = planning_model(load_model(args.planner_run, which="last", platform=args.platform))
    mppi_cfg = dataclasses.replace(mppi.MPPIConfig.for_platform(args.platform),
                                   population=args.planner_population, iterations=1,
                                   explore=args.planner_explore)

    def mixed(platform, world, backend, key, n_envs, seconds, progress=None):
        n_planned = int(round(args.planner_share * n_envs))
        random_key, planner_key = jax.random.split(key)
        parts = []
        if n_envs - n_planned:
            parts.append(random_commands(platform, world, backend, random_key, n_envs - n_planned, seconds,
                                         progress=progress))
        if n_planned:
            parts.append(planner_commands_rollout(simulator, model, mppi_cfg, planner_key, n_planned, seconds,
                                                  progress=progress, respawn=args.respawn))
        return {name: np.concatenate([part[name] for part in parts]) for name in parts[0]}

    return mixed
