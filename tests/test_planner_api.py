"""The one planner protocol: the jitted planner (`make_planner`) and the exported one (`load_exported`)
are called the same way, give the same results bit for bit (a NaN observation included) and compile
their step once across repeated calls."""

import logging

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from fdm_jax.exported import PlanInfo, PlannerState, load_exported
from fdm_jax.models.runs import load_model
from fdm_jax.plan import MPPIConfig, RewardConfig, make_planner
from fdm_jax.plan import export as E

# A one-epoch model rates every candidate risky; without the risk term the planner moves, so that equal
# commands say something.
CFG = MPPIConfig(population=16, iterations=1, rewards=RewardConfig(risk_weight=0.0))
STOP = np.zeros(3, np.float32)
GOAL = np.array([2.0, 0.5], np.float32)


@pytest.fixture(scope="module")
def run(small_fdm_run, tmp_path_factory):
    """A one-epoch FDM run and its export with CFG: (run directory, file)."""
    out = tmp_path_factory.mktemp("planner_api") / "planner.fdmx"
    E.export_run(small_fdm_run, out, CFG, platforms=("cpu",))
    return small_fdm_run, out


PLANNERS = {
    "jitted": lambda run: make_planner(load_model(run[0]), CFG),
    "exported": lambda run: load_exported(run[1]),
}


def one_robot(planner, seed: int = 1) -> dict:
    return {name: value[0] for name, value in E.sample_inputs(planner.inputs, 1, seed=seed).items()}


def with_nan(observation: dict) -> dict:
    """The observation with one NaN in its first field (a sensor dropout)."""
    name = sorted(observation)[0]
    broken = np.array(observation[name])
    broken.flat[3] = np.nan
    return {**observation, name: broken}


def protocol_calls(planner) -> list:
    """The protocol as a user drives it: three warm-started calls for one robot, one with a NaN
    observation, then a batch of three robots of which the second sees NaN. Returns every call's
    (state, command, info)."""
    observation = one_robot(planner)
    results, state = [], planner.init()
    for key in jax.random.split(jax.random.key(0), 3):
        state, command, info = planner(state, observation, GOAL, key)
        results.append((state, command, info))
    results.append(planner(state, with_nan(observation), GOAL, jax.random.key(3)))
    robots = [observation, with_nan(observation), one_robot(planner, seed=2)]
    batch = {name: np.stack([robot[name] for robot in robots]) for name in observation}
    goals = np.array([GOAL, GOAL, [-1.0, 1.0]], np.float32)
    results.append(planner(planner.init(batch=3), batch, goals, jax.random.key(4)))
    return results


def test_the_jitted_and_the_exported_planner_give_the_same_results_bit_for_bit(run):
    jitted, exported = (protocol_calls(PLANNERS[name](run)) for name in ("jitted", "exported"))
    for (state, command, info), want in zip(exported, jitted):
        assert type(state) is PlannerState and type(info) is PlanInfo
        assert jax.tree_util.tree_structure((state, command, info)) == jax.tree_util.tree_structure(want)
        for leaf, want_leaf in zip(jax.tree_util.tree_leaves((state, command, info)), jax.tree_util.tree_leaves(want)):
            np.testing.assert_array_equal(np.asarray(leaf), np.asarray(want_leaf))
    # The comparison is of a planner that moves; a NaN observation stops it and says so, warm start kept.
    assert all(bool(info.valid) and np.abs(np.asarray(command)).max() > 0.05 for _, command, info in jitted[:3])
    (kept, stopped, info), (warm, _, _) = jitted[3], jitted[2]
    assert not bool(info.valid)
    np.testing.assert_array_equal(np.asarray(stopped), STOP)
    np.testing.assert_array_equal(np.asarray(kept.mean), np.asarray(warm.mean))
    _, commands, info = jitted[4]
    np.testing.assert_array_equal(np.asarray(info.valid), [True, False, True])
    np.testing.assert_array_equal(np.asarray(commands[1]), STOP)


@pytest.mark.parametrize("name", sorted(PLANNERS))
def test_three_calls_compile_the_step_once(run, name, caplog):
    planner = PLANNERS[name](run)
    observation = one_robot(planner)
    keys = list(jax.random.split(jax.random.key(0), 3))
    # The goal arrives from the host, then as arrays committed to a device, as a robot stack's might.
    goals = [GOAL, jax.device_put(jnp.asarray(GOAL), jax.devices()[0]), jnp.asarray(GOAL) * 2]
    state = planner.init()
    compiles = []
    for goal, key in zip(goals, keys):
        caplog.clear()
        with caplog.at_level(logging.WARNING), jax.log_compiles():
            state, command, _ = planner(state, observation, goal, key)
            jax.block_until_ready(command)
        compiles.append([r.getMessage()[:40] for r in caplog.records if r.getMessage().startswith("Compiling")])
    assert len(compiles[0]) == 1 and "_plan" in compiles[0][0]
    assert compiles[1:] == [[], []]


@pytest.mark.parametrize("name", sorted(PLANNERS))
@pytest.mark.parametrize(
    "call, message",
    [
        (lambda p, obs: p(p.init(), obs, GOAL, 0), r"PRNG key, got int; pass jax.random.key\(seed\)"),
        (lambda p, obs: p(p.init(), obs, GOAL, jax.random.PRNGKey(0)), "raw key data.*wrap_key_data"),
        (lambda p, obs: p(p.init(), obs, GOAL, jax.random.split(jax.random.key(0), 2)), "pass one key"),
        (lambda p, obs: p.init(jax.random.key(0)), "init takes no key"),
        (lambda p, obs: p.init(batch=0), "positive int"),
        (lambda p, obs: p(p.init(batch=2), obs, GOAL, jax.random.key(0)), r"planner\.init\(\)"),
        (lambda p, obs: p(p.init(), {}, GOAL, jax.random.key(0)), "observation has no field"),
    ],
)
def test_bad_arguments_say_what_to_pass(run, name, call, message):
    planner = PLANNERS[name](run)
    with pytest.raises(ValueError, match=message):
        call(planner, one_robot(planner))
