"""`Simulator.run` on MuJoCo C (one compiled call between physics calls) gives bit for bit the records of the
same rollout stepped with the per-tick API (`host_tick`, then `respawn`), with and without respawns."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from fdm_jax.data import commands as commands_lib
from fdm_jax.sim.rollout import COMMAND_HOLD_TICKS, Simulator, stack_records
from fdm_jax.terrain import build_world

SEED = 3
N_ENVS = 8
N_TICKS = 300


def per_tick_run(sim: Simulator, qpos, qvel, commands: np.ndarray, pool) -> dict[str, np.ndarray]:
    """The records of `Simulator.run` built from the per-tick API: commands [T, N, 3], pool [N, K, nq] or None."""
    phys, state = sim.initial(qpos, qvel)
    episode = jnp.zeros(len(qpos), jnp.int32)
    records, episodes = [state.record], [np.asarray(episode)]
    for command in commands:
        phys, state = sim.host_tick(phys, state, command)
        records.append(state.record)
        episodes.append(np.asarray(episode))
        if pool is not None and np.asarray(state.frozen).any():
            phys, state, episode = sim.respawn(sim.terrain, phys, state, episode, jnp.asarray(pool, jnp.float32))
    return stack_records(records, commands, episodes)


@pytest.mark.parametrize("platform, respawn", [("quadruped_scripted", True), ("quadruped_scripted", False), ("wheeled", True)])
def test_run_matches_the_per_tick_api_bit_for_bit(platform, respawn):
    sim = Simulator(platform, build_world("train", SEED), "mujoco")
    qpos, qvel = sim.spawn(SEED, N_ENVS)
    schedule = commands_lib.command_schedule(jax.random.key(SEED), N_ENVS, N_TICKS,
                                             commands_lib.CommandConfig())
    commands = np.stack([schedule[:, t // COMMAND_HOLD_TICKS] for t in range(N_TICKS)]).astype(np.float32)
    pool = sim.spawn_pool(SEED + 1, N_ENVS, 2) if respawn else None
    got = sim.run(qpos, qvel, lambda t: commands[t], N_TICKS, respawn=pool)
    want = per_tick_run(sim, qpos, qvel, commands, pool)
    assert set(got) == set(want)
    for name in want:
        np.testing.assert_array_equal(got[name], want[name], err_msg=name)
    ended = want["failed"] | ~want["valid"]
    assert ended.any(), "the test needs envs that end: respawns or frozen envs are what it checks"
    if respawn:
        assert want["episode"].max() > 0
