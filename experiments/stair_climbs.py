"""Why the learned planner loses to the oracle in nav3d: can the robot climb the benchmark's obstacles
open loop, and what does the model say about it?

    python experiments/stair_climbs.py --run experiments/results/medium/model --speeds 0.3 0.5 0.8

For every nav3d tile of `navigate --world nav3d --seed SEED --episodes EPISODES` the robot starts where
the benchmark starts it and walks straight ahead at a constant speed (no replanning) for as long as 5.5 m
of commanded motion takes; a climb succeeds when it ends 3.5 m ahead or more without a failure label
(the goal is 4 m ahead). Beside each walk: the failure probability the
model of --run gives that command sequence (10 steps of 0.5 s) from the same start, as the planner would
score it. A model that is right about open-loop walks can still be too cautious for a planner that
corrects its course every 0.5 s, as the oracle does.
"""

from __future__ import annotations

import dataclasses
import pathlib

import jax
import jax.numpy as jnp
import numpy as np
import tyro

from fdm_jax import configure_runtime, load_model
from fdm_jax.io import emit_json
from fdm_jax.plan import mppi, observe
from fdm_jax.plan.api import select_inputs
from fdm_jax.plan.model import planning_model
from fdm_jax.plan.navigate import benchmark_world
from fdm_jax.sim.env import CONTROL_DT
from fdm_jax.sim.rollout import Simulator

WALK_M, CLIMBED_M = 5.5, 3.5  # walks long enough to get 3.5 m ahead on a slope at any speed


@dataclasses.dataclass(frozen=True)
class StairClimbArgs:
    run: pathlib.Path
    """Training run (or published model) of an FDM."""
    speeds: tuple[float, ...] = (0.3, 0.5, 0.8)
    """Forward speeds of the straight walks, m/s."""
    seed: int = 0
    episodes: int = 32
    json: str | None = None
    """Also write the figures to this JSON file."""


def straight_walks(args: StairClimbArgs) -> dict:
    """Per tile kind and speed: climbs / tiles, and the model's mean failure probability of the walks that
    climbed and of those that did not; per stair tile (step height m, climbed, probability)."""
    world, tiles = benchmark_world("nav3d", args.seed, args.episodes)
    n = args.episodes
    model = load_model(args.run)
    planner_model = planning_model(model)
    sim = Simulator(model.platform, world, "mujoco")
    qpos, qvel = sim.standing(tiles.start_xy[:n], tiles.start_yaw[:n])
    _, state = sim.initial(qpos, qvel)
    history = jax.vmap(observe.init_history)(state.record)
    observation = jax.vmap(lambda h: select_inputs(
        planner_model, observe.observation_from_history(h, sim.grid), ()))(history)
    score = jax.jit(jax.vmap(lambda obs, cmd: mppi.rollout(planner_model, planner_model.params, obs, cmd[None])[1][0]))
    kinds = np.asarray(tiles.kind[:n])
    report = {}
    for speed in args.speeds:
        command = np.tile(np.array([speed, 0.0, 0.0], np.float32), (n, 1))
        probability = np.asarray(score(observation, jnp.tile(command[:, None], (1, 10, 1)))).max(axis=-1)
        records = sim.run(qpos, qvel, lambda _: command, int(round(WALK_M / speed / CONTROL_DT)))
        ahead = records["pos_world"][:, -1, 0] - records["pos_world"][:, 0, 0]
        climbed = ~records["failed"][:, -1] & (ahead > CLIMBED_M)
        per_kind = {}
        for kind in sorted(set(kinds)):
            sel = kinds == kind
            per_kind[kind] = {
                "climbed": int(climbed[sel].sum()), "tiles": int(sel.sum()),
                "p_fail_climbed": float(probability[sel & climbed].mean()) if (sel & climbed).any() else None,
                "p_fail_not_climbed": float(probability[sel & ~climbed].mean()) if (sel & ~climbed).any() else None}
        per_kind["stair_tiles"] = [[round(float(h), 2), bool(c), round(float(p), 2)] for h, c, p, k in
                                   zip(tiles.param[:n], climbed, probability, kinds) if k == "stairs"]
        report[f"{speed:g} m/s"] = per_kind
    return report


if __name__ == "__main__":
    configure_runtime()
    args = tyro.cli(StairClimbArgs)
    emit_json(straight_walks(args), args.json)
