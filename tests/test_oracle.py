"""The oracle planner: its forecasts are what the simulator does from the robots' true states, it sees a
wall as a failure, with several pushed clones per candidate it forecasts their mean and failed share, and in
the closed loop each robot plans from its own state whatever the batch order."""

import dataclasses

import jax
import numpy as np
import pytest

from fdm_jax.plan import closed_loop as L
from fdm_jax.plan import mppi
from fdm_jax.plan import navigate as N
from fdm_jax.plan import oracle as O
from fdm_jax.sim.rollout import COMMAND_HOLD_TICKS, Simulator
from fdm_jax.terrain.grid import World

RES = 0.05
HORIZON = 3
SMALL = dataclasses.replace(O.oracle_mppi_config(mppi.MPPIConfig(horizon=HORIZON)), population=4)


def _wall_world() -> World:
    """12 m of flat ground with a 1 m high, 0.2 m thick wall across x = 0 for |y| <= 1 m."""
    n = int(12.0 / RES) + 1
    heights = np.zeros((n, n), np.float32)
    axis = World.from_heights(heights, RES).origin[0] + RES * np.arange(n)
    heights[np.ix_(np.abs(axis) <= 1.0, np.abs(axis) <= 0.1)] = 1.0
    return World.from_heights(heights, RES, name="wall")


@pytest.fixture(scope="module")
def sim():
    return Simulator("quadruped_scripted", _wall_world(), backend="mujoco")


def _walking(sim, xy, ticks=30):
    """Robots at xy [N, 2] facing +x, after `ticks` ticks of walking at 0.4 m/s (mid-gait)."""
    phys, state = sim.initial(*sim.standing(np.asarray(xy, float), np.zeros(len(xy))))
    for _ in range(ticks):
        phys, state = sim.host_tick(phys, state, np.tile([[0.4, 0.0, 0.0]], (len(xy), 1)))
    return phys, state


def test_oracle_forecast_is_what_the_simulator_does(sim):
    phys, state = _walking(sim, [[-3.0, -2.0], [-3.0, 2.0]])
    oracle = O.SimulatorOracle(sim)
    oracle.set_truth(phys, state)
    commands = np.random.default_rng(0).uniform([-0.1, -0.1, -0.6], [1.0, 0.1, 0.6], (2, 3, HORIZON, 3))
    pose, failure = oracle.simulate(commands.astype(np.float32))
    assert pose.shape == (2, 3, HORIZON, 4) and failure.shape == (2, 3, HORIZON) and not failure.any()
    # Robot 1, candidate 2, alone: the same physics and gait from the same state.
    one_phys, one = phys[1:2], jax.tree.map(lambda x: x[1:2], state)
    start_xy, start_yaw = np.asarray(one.record.pos_world[0, :2]), float(one.record.yaw[0])
    for step in range(HORIZON):
        for _ in range(COMMAND_HOLD_TICKS):
            one_phys, one = sim.host_tick(one_phys, one, commands[1, 2, step][None].astype(np.float32))
        c, s = np.cos(start_yaw), np.sin(start_yaw)
        d = np.asarray(one.record.pos_world[0, :2]) - start_xy
        np.testing.assert_allclose(pose[1, 2, step, :2], [c * d[0] + s * d[1], -s * d[0] + c * d[1]], atol=1e-4)
    assert np.linalg.norm(pose[1, 2, -1, :2]) > 0.1  # it moved


def test_perturbed_oracle_forecasts_robots_indistinguishable_from_the_true_one(sim):
    phys, state = _walking(sim, [[-3.0, -2.0]])
    commands = np.tile(np.array([0.6, 0.0, 0.2], np.float32), (1, 4, HORIZON, 1))
    final_xy = {}
    for push in (0.0, 1e-3):
        oracle = O.SimulatorOracle(sim, perturbation_mps=push, seed=0)
        oracle.set_truth(phys, state)
        pose, failure = oracle.simulate(commands)
        assert not failure.any()
        final_xy[push] = pose[0, :, -1, :2]
    spread = {push: np.ptp(xy, axis=0).max() for push, xy in final_xy.items()}
    assert spread[0.0] == 0.0  # four exact clones, four equal outcomes
    travelled = np.linalg.norm(final_xy[1e-3], axis=-1).min()
    assert 0.0 < spread[1e-3] < 0.05 * travelled  # four nearby robots, nearby outcomes
    with pytest.raises(ValueError, match="perturbation must be a speed"):
        O.SimulatorOracle(sim, perturbation_mps=-1.0)


def test_oracle_sees_the_wall_as_a_failure(sim):
    phys, state = _walking(sim, [[-0.8, 0.0]], ticks=5)
    oracle = O.SimulatorOracle(sim)
    oracle.set_truth(phys, state)
    into, away = [1.0, 0.0, 0.0], [-0.1, 0.0, 0.0]
    commands = np.array([[[into] * HORIZON, [away] * HORIZON]], np.float32)
    _, failure = oracle.simulate(commands)
    assert failure[0, 0, -1] == 1.0 and not failure[0, 1].any()
    assert np.all(np.diff(failure[0, 0]) >= 0)  # once failed, failed


def test_oracle_with_clones_forecasts_their_mean_pose_and_failed_share(sim):
    phys, state = _walking(sim, [[-0.8, 0.0]], ticks=5)
    into, away = [1.0, 0.0, 0.0], [-0.1, 0.0, 0.0]
    commands = np.array([[[into] * HORIZON, [away] * HORIZON]], np.float32)
    forecasts = {}
    for clones, push in ((1, 0.0), (3, 1e-3)):
        oracle = O.SimulatorOracle(sim, perturbation_mps=push, seed=0, clones=clones)
        oracle.set_truth(phys, state)
        forecasts[clones] = oracle.simulate(commands)
    pose, failure = forecasts[3]
    assert pose.shape == (1, 2, HORIZON, 4) and failure.shape == (1, 2, HORIZON)
    np.testing.assert_allclose(failure * 3, np.round(failure * 3), atol=1e-6)  # shares of three clones
    assert failure[0, 0, -1] == 1.0 and not failure[0, 1].any()
    np.testing.assert_allclose(pose[0, 1], forecasts[1][0][0, 1], atol=0.02)  # three robots as good as one
    with pytest.raises(ValueError, match="exact clones all do the same"):
        O.SimulatorOracle(sim, clones=2)


def test_each_robot_plans_from_its_own_state_in_any_batch_order(sim):
    oracle = O.SimulatorOracle(sim)
    loop = L.ClosedLoop(sim, L.planning_policy(oracle.planning_model(), SMALL), COMMAND_HOLD_TICKS,
                        on_decide=oracle.set_truth)
    xy = np.array([[-3.0, -2.0], [2.0, 2.0]])
    goals = xy + np.array([[3.0, 0.0], [0.0, -1.5]])
    keys = jax.random.split(jax.random.key(0), 2)

    def run(order):
        qpos, qvel = sim.standing(xy[order], np.zeros(2))
        result = loop.run(qpos, qvel, None, L.initial_policy_state(SMALL, goals[order]), keys[order],
                          2 * COMMAND_HOLD_TICKS)
        return result.records["command"]

    forward, backward = run(np.array([0, 1])), run(np.array([1, 0]))
    np.testing.assert_allclose(forward[0], backward[1], atol=1e-5)
    np.testing.assert_allclose(forward[1], backward[0], atol=1e-5)
    assert not np.allclose(forward[0], forward[1])  # two robots, two goals, two plans


def test_oracle_needs_the_host_backend_and_no_run(tmp_path):
    with pytest.raises(ValueError, match="backend mujoco"):
        O.SimulatorOracle(Simulator("quadruped_scripted", _wall_world(), backend="mjx"))
    with pytest.raises(ValueError, match="leave out --run"):
        N.navigate_main(N.NavigateArgs(world="nav2d", planner="oracle", out=tmp_path, run=tmp_path, episodes=1))
