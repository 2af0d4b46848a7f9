"""Time-correlated command samplers: ranges, correlation, determinism, the linear/normal mix."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from fdm_jax.data.commands import (CommandConfig, CommandState, command_init, command_next,
                                   sample_command_sequence)

CFG = CommandConfig()
PLANNER = dataclasses.replace(CFG, vx_range=(-0.1, 1.0), vy_range=(-0.1, 0.1), yaw_rate_range=(-0.66, 0.66))
N_ENVS, N_COMMANDS = 256, 60


@pytest.fixture(scope="module")
def sequences():
    """sequences(cfg) -> [N_ENVS, N_COMMANDS, 3] for envs 0..N_ENVS-1 of seed 0."""
    fn = jax.jit(jax.vmap(sample_command_sequence, in_axes=(0, None, None)), static_argnums=(1, 2))
    keys = jax.random.split(jax.random.key(0), N_ENVS)
    return lambda cfg: np.asarray(fn(keys, N_COMMANDS, cfg))


@pytest.fixture(scope="module")
def states():
    """The sampler states of one env over 200 commands: a CommandState of [200, ...] arrays."""
    def run(key):
        k_init, k_steps = jax.random.split(key)
        init = command_init(k_init, CFG)
        _, rest = jax.lax.scan(lambda s, k: (command_next(s, k, CFG)[0],) * 2, init, jax.random.split(k_steps, 199))
        return jax.tree.map(lambda a, b: jnp.concatenate([a[None], b]), init, rest)
    return jax.jit(run)(jax.random.key(3))


@pytest.mark.parametrize("cfg", [CFG, PLANNER], ids=["train", "planner"])
def test_commands_stay_in_range(sequences, cfg):
    seq = sequences(cfg)
    assert seq.shape == (N_ENVS, N_COMMANDS, 3)
    assert np.all(seq >= np.asarray(cfg.low)) and np.all(seq <= np.asarray(cfg.high))
    # and they use the range: both ends of vx are approached
    assert seq[..., 0].min() < cfg.vx_range[0] + 0.1 and seq[..., 0].max() > cfg.vx_range[1] - 0.1


def test_no_sideways_commands_for_a_platform_without_them(sequences):
    seq = sequences(dataclasses.replace(CFG, vy_range=(0.0, 0.0)))
    assert np.all(seq[..., 1] == 0.0) and np.std(seq[..., 0]) > 0.1


def test_commands_are_time_correlated(sequences):
    seq = sequences(CFG)
    width = np.asarray(CFG.high - CFG.low)
    for dim in range(3):
        now, nxt = seq[:, :-1, dim].ravel(), seq[:, 1:, dim].ravel()
        assert np.corrcoef(now, nxt)[0, 1] > 0.6
        # successive commands are much closer than independent uniform draws (mean gap width / 3)
        assert np.mean(np.abs(nxt - now)) < 0.12 * width[dim]


def test_deterministic_per_key():
    fn = jax.jit(sample_command_sequence, static_argnums=(1, 2))
    a, b, c = (fn(jax.random.key(k), N_COMMANDS, CFG) for k in (7, 7, 8))
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)


def test_mix_of_linear_and_normal_segments():
    inits = jax.jit(jax.vmap(lambda k: command_init(k, CFG)))(jax.random.split(jax.random.key(1), 4000))
    assert float(jnp.mean(inits.linear)) == pytest.approx(CFG.linear_fraction, abs=0.03)
    assert np.all((inits.beta >= CFG.beta_min) & (inits.beta <= 1.0))
    sigma_max = CFG.sigma_scale * 0.5 * np.asarray(CFG.high - CFG.low)
    assert np.all(inits.sigma <= sigma_max) and np.all(inits.sigma >= 0)


def test_segments_are_redrawn_every_10_commands(states):
    changed = np.flatnonzero(np.diff(np.asarray(states.beta)) != 0) + 1  # index of the first command of a new beta
    np.testing.assert_array_equal(changed, np.arange(CFG.redraw_every, 200, CFG.redraw_every))
    assert 0 < np.mean(states.linear[::CFG.redraw_every]) < 1  # both samplers appear over 20 segments


def _state(command, linear, beta=0.5, sigma=(0.0, 0.0, 0.0)):
    return CommandState(command=jnp.asarray(command, jnp.float32), linear=jnp.asarray(linear),
                        beta=jnp.asarray(beta, jnp.float32), sigma=jnp.asarray(sigma, jnp.float32),
                        age=jnp.ones((), jnp.int32))


def test_linear_step_moves_towards_a_random_target():
    start, beta = jnp.array([1.0, 0.2, -0.5]), 0.8
    keys = jax.random.split(jax.random.key(2), 500)
    nxt = jax.jit(jax.vmap(lambda k: command_next(_state(start, True, beta), k, CFG)[1]))(keys)
    # a_next = beta a + (1 - beta) a_rand with a_rand uniform in the range
    a_rand = (np.asarray(nxt) - beta * np.asarray(start)) / (1 - beta)
    assert np.all(a_rand >= np.asarray(CFG.low) - 1e-4) and np.all(a_rand <= np.asarray(CFG.high) + 1e-4)
    np.testing.assert_allclose(a_rand.mean(0), 0.5 * np.asarray(CFG.low + CFG.high), atol=0.1)


def test_normal_step_is_a_random_walk_of_sigma():
    start, sigma = jnp.array([0.7, 0.0, 0.0]), (0.1, 0.05, 0.0)
    keys = jax.random.split(jax.random.key(4), 2000)
    nxt = np.asarray(jax.jit(jax.vmap(lambda k: command_next(_state(start, False, sigma=sigma), k, CFG)[1]))(keys))
    np.testing.assert_allclose(nxt.std(0), sigma, atol=0.01)
    np.testing.assert_allclose(nxt.mean(0), start, atol=0.01)


def test_bad_config_is_refused():
    with pytest.raises(ValueError, match="vx_range"):
        CommandConfig(vx_range=(1.0, -1.0))
    with pytest.raises(ValueError, match="linear_fraction"):
        CommandConfig(linear_fraction=1.5)
