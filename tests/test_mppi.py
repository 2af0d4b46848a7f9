"""The MPPI planner: sampling, weights, convergence, obstacle avoidance, the shared encoding, the API."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from fdm_jax.geometry import integrate_velocities as _integrate
from fdm_jax.models.integrate import PREDICTION_DT_S
from fdm_jax.plan import MPPIConfig, PlanningModel, constant_velocity_model, make_planner
from fdm_jax.plan.bench import random_fdm_model, random_observation
from fdm_jax.plan.mppi import correlation_matrix, exponential_weights, optimize, rollout, sample_candidates
from fdm_jax.geometry import pose_in_frame


def integrate_velocities(vel_base, dt=PREDICTION_DT_S):
    return _integrate(vel_base, dt)

SMALL = MPPIConfig(population=128, iterations=2)
PULL_DISTANCE = SMALL.rewards.pull_distance


# --- sampling and weights -------------------------------------------------------------------------


def test_candidates_stay_in_the_command_ranges_and_start_with_the_mean():
    mean = jnp.tile(jnp.array([0.95, -0.1, 0.3]), (10, 1))  # at / near the bounds
    commands = np.asarray(sample_candidates(jax.random.key(0), mean, SMALL))
    assert commands.shape == (128, 10, 3)
    assert np.all(commands >= np.array(SMALL.command_low) - 1e-6)
    assert np.all(commands <= np.array(SMALL.command_high) + 1e-6)
    np.testing.assert_allclose(commands[0], np.asarray(mean))
    # Broad noise: the samples cover most of each range.
    span = commands.max(axis=(0, 1)) - commands.min(axis=(0, 1))
    assert np.all(span > 0.8 * (np.array(SMALL.command_high) - np.array(SMALL.command_low)))


def test_wheeled_candidates_never_move_sideways():
    cfg = MPPIConfig.for_platform("wheeled", population=64)
    commands = np.asarray(sample_candidates(jax.random.key(1), jnp.zeros((10, 3)), cfg))
    assert np.all(np.isfinite(commands))
    assert np.all(commands[..., 1] == 0.0)
    assert commands[..., 0].std() > 0.1


def test_correlation_keeps_a_constant_perturbation_constant():
    matrix = correlation_matrix(10, 0.5)
    np.testing.assert_allclose(matrix.sum(axis=1), np.ones(10), rtol=1e-6)
    assert np.all(np.triu(matrix, 1) == 0)  # no step depends on later noise


def lag_one_correlation(commands):
    a, b = commands[:, :-1, 0].ravel(), commands[:, 1:, 0].ravel()
    return np.corrcoef(a, b)[0, 1]


def test_time_correlation_smooths_the_sequences():
    mean = jnp.tile(jnp.array([0.45, 0.0, 0.0]), (10, 1))
    rough, smooth = (
        np.asarray(sample_candidates(jax.random.key(2), mean, dataclasses.replace(SMALL, time_correlation=beta)))
        for beta in (0.0, 0.8)
    )
    assert abs(lag_one_correlation(rough)) < 0.2
    assert lag_one_correlation(smooth) > 0.6


def test_weights_are_a_proper_softmax():
    reward = jnp.array([-3.0, -1.0, -1.0, -2000.0, 0.5])
    weights = np.asarray(exponential_weights(reward, 1.0))
    expected = np.exp(np.asarray(reward) - 0.5)
    np.testing.assert_allclose(weights, expected / expected.sum(), rtol=1e-6)
    assert weights.sum() == pytest.approx(1.0)
    np.testing.assert_allclose(np.asarray(exponential_weights(reward - 1e4, 1.0)), weights, rtol=1e-5)
    flatter = np.asarray(exponential_weights(reward, 10.0))
    assert flatter.max() < weights.max() and flatter[0] > weights[0]  # a higher temperature flattens them


# --- optimisation ---------------------------------------------------------------------------------


def test_mppi_converges_to_the_optimum_of_a_quadratic():
    target = jnp.array([0.6, -0.05, 0.3]) * jnp.linspace(0.5, 1.0, 10)[:, None]
    cfg = MPPIConfig(population=256, iterations=40, noise_fraction=0.1, temperature=0.1, time_correlation=0.0,
                     execute="mean")

    def evaluate(commands):
        return -jnp.sum((commands - target) ** 2, axis=(1, 2)), ()

    plan, last = jax.jit(lambda key: optimize(evaluate, jnp.zeros((10, 3)), key, cfg))(jax.random.key(3))
    start_error = float(jnp.linalg.norm(target))
    assert float(jnp.linalg.norm(plan - target)) < 0.1 * start_error
    assert float(last.weights.sum()) == pytest.approx(1.0, rel=1e-5)


def test_exploring_executes_a_random_candidate_that_often():
    cfg = MPPIConfig(population=64, iterations=1, explore=0.3)

    def evaluate(commands):
        return -jnp.sum(commands ** 2, axis=(1, 2)), ()

    @jax.jit
    def explored(key):
        plan, last = optimize(evaluate, jnp.zeros((10, 3)), key, cfg)
        best = last.commands[jnp.argmax(last.reward)]
        return ~jnp.all(plan == best), jnp.any(jnp.all(plan == last.commands, axis=(1, 2)))

    away, among = jax.vmap(explored)(jax.random.split(jax.random.key(0), 400))
    assert bool(among.all()), "an explored plan is one of the candidates"
    assert 0.22 < float(away.mean()) < 0.38  # 0.3, less the draws that hit the best one (1 in 64)


@pytest.fixture(scope="module")
def const_vel_planner():
    return make_planner(constant_velocity_model(), SMALL)


def test_replanning_brings_the_predicted_end_onto_the_goal(const_vel_planner):
    goal = jnp.array([3.0, 1.2])
    state = const_vel_planner.init()
    for key in jax.random.split(jax.random.key(4), 12):  # a robot that does not move: the same goal
        state, command, info = const_vel_planner(state, {}, goal, key)
    terminal = integrate_velocities(info.plan)[-1, :2]
    assert float(jnp.linalg.norm(terminal - goal)) < PULL_DISTANCE
    np.testing.assert_allclose(np.asarray(command), np.asarray(info.plan[0]))
    np.testing.assert_allclose(np.asarray(state.mean[:-1]), np.asarray(info.plan[1:]))


# --- obstacle avoidance in closed loop ------------------------------------------------------------

WALL_X = (1.5, 2.5)
WALL_Y = (-1.0, 1.0)
GOAL_WORLD = np.array([4.0, 0.0])


def in_wall(xy):
    return (xy[..., 0] > WALL_X[0]) & (xy[..., 0] < WALL_X[1]) & (xy[..., 1] > WALL_Y[0]) & (xy[..., 1] < WALL_Y[1])


def to_world(pose_world, pose_robot):
    """pose_world [3] (x, y, yaw); pose_robot [..., 4] (x, y, sin, cos) in its frame -> [..., 3] world."""
    x0, y0, yaw0 = pose_world[0], pose_world[1], pose_world[2]
    c, s = jnp.cos(yaw0), jnp.sin(yaw0)
    x = x0 + c * pose_robot[..., 0] - s * pose_robot[..., 1]
    y = y0 + s * pose_robot[..., 0] + c * pose_robot[..., 1]
    return jnp.stack([x, y, yaw0 + jnp.arctan2(pose_robot[..., 2], pose_robot[..., 3])], axis=-1)


def wall_model():
    """Constant velocity that reports certain failure from the step whose pose is inside the wall.

    The observation is the robot's world pose (encode reads it once); the wall is fixed in the world.
    """

    def encode(params, observation):
        return observation["pose_world"]

    def forecast(params, pose_world, commands):
        pose = integrate_velocities(commands)
        entered = in_wall(to_world(pose_world, pose)[..., :2])
        return pose, jnp.cumsum(entered, axis=-1).clip(0, 1).astype(commands.dtype)

    return PlanningModel(encode, forecast, inputs={"pose_world": (3,)}, name="wall")


def test_planner_steers_around_a_wall_the_model_reports_as_failure():
    planner = make_planner(wall_model(), MPPIConfig(population=256, iterations=2))
    pose_world = jnp.zeros(3)
    state = planner.init()
    visited = []
    for key in jax.random.split(jax.random.key(5), 30):
        goal_robot = pose_in_frame(jnp.asarray(GOAL_WORLD), 0.0, pose_world[:2], pose_world[2])[:2]
        if float(jnp.linalg.norm(goal_robot)) < 0.3:
            break
        state, command, _ = planner(state, {"pose_world": pose_world}, goal_robot, key)
        # The toy world moves exactly as the model predicts: one 0.5 s step of the command.
        pose_world = to_world(pose_world, integrate_velocities(command[None])[0])
        visited.append(np.asarray(pose_world[:2]))
    visited = np.array(visited)
    assert not in_wall(visited).any()
    # The terminal-only goal reward slows the robot near the goal (it aims to arrive at the horizon's end).
    assert np.linalg.norm(visited - GOAL_WORLD, axis=-1).min() < 0.7
    # It did go past the wall, not around the field: the path is short.
    assert np.abs(visited[:, 1]).max() < 2.5


def danger_model(base: float) -> PlanningModel:
    """Constant velocity whose failure probability is base + 0.3 tanh(x) at every step: highest ahead, least
    when backing off."""

    def forecast(params, encoding, commands):
        pose = integrate_velocities(commands)
        return pose, base + 0.3 * jnp.tanh(pose[..., 0])

    return PlanningModel(lambda params, observation: (), forecast, name="danger")


@pytest.mark.parametrize("unsafe_plan", ["stop", "least_risky"])
def test_a_plan_the_model_rates_risky_is_replaced_where_asked(unsafe_plan):
    goal, key = jnp.array([3.0, 0.0]), jax.random.key(3)
    cfg = dataclasses.replace(SMALL, rewards=dataclasses.replace(SMALL.rewards, risk_threshold=0.2))

    def call(model, **overrides):
        planner = make_planner(model, dataclasses.replace(cfg, **overrides))
        return planner(planner.init(), {}, goal, key)

    # Every candidate is risky (the probability never falls below 0.3): the paper's planner heads on.
    _, paper_command, _ = call(danger_model(0.6))
    assert paper_command[0] > 0.2
    state, command, info = call(danger_model(0.6), unsafe_plan=unsafe_plan)
    if unsafe_plan == "stop":
        np.testing.assert_array_equal(np.asarray(command), np.zeros(3))
        np.testing.assert_array_equal(np.asarray(state.mean), np.zeros((10, 3)))
    else:
        highest = np.asarray(0.6 + 0.3 * np.tanh(integrate_velocities(info.commands)[..., 0])).max(axis=-1)
        np.testing.assert_array_equal(np.asarray(info.plan), np.asarray(info.commands)[highest.argmin()])
        assert command[0] < 0  # backing off
    # Where the plan is safe nothing changes (a probability below 0.1 at every step).
    np.testing.assert_array_equal(np.asarray(call(danger_model(-0.2))[1]),
                                  np.asarray(call(danger_model(-0.2), unsafe_plan=unsafe_plan)[1]))


# --- shared encoding ------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def random_fdm():
    """The learned FDM's architecture (fdm_jax.models.fdm) with random parameters, as a planning model."""
    return random_fdm_model(seed=0)


def test_shared_encoding_rollout_equals_the_naive_one(random_fdm):
    observation = random_observation(random_fdm, jax.random.key(6))
    commands = sample_candidates(jax.random.key(7), jnp.zeros((10, 3)), SMALL)[:6]
    shared, naive = (
        jax.jit(lambda obs, c, s=s: rollout(random_fdm, random_fdm.params, obs, c, shared_encoding=s))(
            observation, commands
        )
        for s in (True, False)
    )
    for a, b in zip(shared, naive):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-5, atol=1e-5)
    assert float(jnp.abs(shared[0][0] - shared[0][1]).max()) > 1e-3  # distinct commands, distinct futures


def test_planner_runs_on_the_learned_model(random_fdm):
    planner = make_planner(random_fdm, MPPIConfig(population=16, iterations=1))
    observation = random_observation(random_fdm, jax.random.key(8))
    state, command, info = planner(planner.init(), observation, jnp.array([2.0, 0.0]),
                                   jax.random.key(9))
    assert command.shape == (3,) and info.pose.shape == (16, 10, 4) and info.failure_prob.shape == (16, 10)
    assert np.all((np.asarray(info.failure_prob) >= 0) & (np.asarray(info.failure_prob) <= 1))


# --- batching, jit, scan --------------------------------------------------------------------------


def test_batched_call_plans_each_robot_for_its_goal(const_vel_planner):
    goals = jnp.array([[1.0, 2.5], [1.0, -2.5]])
    state = const_vel_planner.init(batch=2)
    assert state.mean.shape == (2, 10, 3)
    state, command, info = const_vel_planner(state, {}, goals, jax.random.key(10))
    assert command.shape == (2, 3) and info.pose.shape == (2, SMALL.population, 10, 4)
    terminal_y = integrate_velocities(info.plan)[:, -1, 1]
    assert float(terminal_y[0]) > 1.0 and float(terminal_y[1]) < -1.0


def test_planner_runs_vmapped_inside_a_jitted_scan(const_vel_planner):
    goals = jnp.array([[2.0, 1.0], [3.0, -0.5]])
    keys = jax.random.split(jax.random.key(11), (3, 2))
    state0 = const_vel_planner.init(batch=2)

    @jax.jit
    def loop(state):
        def body(state, step_keys):
            state, command, _ = jax.vmap(const_vel_planner, in_axes=(0, None, 0, 0))(state, {}, goals, step_keys)
            return state, command

        return jax.lax.scan(body, state, keys)[1]

    scanned = np.asarray(loop(state0))
    for robot in range(2):
        state = jax.tree_util.tree_map(lambda x: x[robot], state0)
        for step in range(3):
            state, command, _ = const_vel_planner(state, {}, goals[robot], keys[step, robot])
            np.testing.assert_allclose(scanned[step, robot], np.asarray(command), rtol=1e-5, atol=1e-6)


# --- bad input ------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def scan_planner():
    model = PlanningModel(
        lambda p, obs: obs["height_scan"].mean(),
        lambda p, enc, c: (integrate_velocities(c), jnp.zeros(c.shape[:-1]) + 0.0 * enc),
        inputs={"height_scan": (60, 46)},
        name="scan",
    )
    return make_planner(model, SMALL)


@pytest.mark.parametrize(
    "goal, message",
    [
        (jnp.array([1.0, 0.0, 0.0]), "goal has shape"),
        (jnp.zeros((2, 2, 2)), "goal has shape"),
    ],
)
def test_bad_goals_are_rejected(scan_planner, goal, message):
    state = scan_planner.init()
    with pytest.raises(ValueError, match=message):
        scan_planner(state, {"height_scan": jnp.zeros((60, 46))}, goal, jax.random.key(0))


@pytest.mark.parametrize(
    "observation, message",
    [
        ({}, "no field 'height_scan'"),
        ({"height_scan": jnp.zeros((46, 60))}, r"observation\['height_scan'\] has shape \(46, 60\)"),
        ([jnp.zeros((60, 46))], "must be a dict"),
    ],
)
def test_bad_observations_are_rejected(scan_planner, observation, message):
    state = scan_planner.init()
    with pytest.raises(ValueError, match=message):
        scan_planner(state, observation, jnp.array([1.0, 0.0]), jax.random.key(0))


@pytest.mark.parametrize("under_jit", [False, True])
def test_a_nan_observation_or_goal_gives_the_stop_command_and_is_flagged(scan_planner, under_jit):
    state = scan_planner.init()
    scan, goal = jnp.zeros((60, 46)), jnp.array([2.0, 0.5])

    def plan(scan, goal):
        return scan_planner(state, {"height_scan": scan}, goal, jax.random.key(1))

    plan = jax.jit(plan) if under_jit else plan
    good_state, good, good_info = plan(scan, goal)
    assert bool(good_info.valid) and np.abs(np.asarray(good)).max() > 0
    for bad_scan, bad_goal in [(scan.at[3, 4].set(jnp.nan), goal), (scan, goal.at[1].set(jnp.inf))]:
        kept, stopped, info = plan(bad_scan, bad_goal)
        assert not bool(info.valid) and np.all(np.asarray(stopped) == 0.0)
        np.testing.assert_array_equal(np.asarray(kept.mean), np.asarray(state.mean))  # the warm start is kept


def test_integer_observations_plan_as_their_float_values(scan_planner):
    state, goal, key = scan_planner.init(), jnp.array([2.0, 0.5]), jax.random.key(1)
    _, as_int, _ = scan_planner(state, {"height_scan": np.ones((60, 46), np.int32)}, goal, key)
    _, as_float, _ = scan_planner(state, {"height_scan": np.ones((60, 46), np.float32)}, goal, key)
    np.testing.assert_array_equal(np.asarray(as_int), np.asarray(as_float))
    assert np.abs(np.asarray(as_int)).max() > 0


def test_a_batch_needs_a_batched_observation_and_state(scan_planner):
    goals = jnp.zeros((2, 2))
    with pytest.raises(ValueError, match="a batch of 2"):
        scan_planner(scan_planner.init(batch=2), {"height_scan": jnp.zeros((60, 46))},
                     goals, jax.random.key(0))
    with pytest.raises(ValueError, match="planner state"):
        scan_planner(scan_planner.init(), {"height_scan": jnp.zeros((2, 60, 46))}, goals,
                     jax.random.key(0))


def test_a_model_breaking_the_protocol_is_named():
    model = PlanningModel(lambda p, o: (), lambda p, e, c: (integrate_velocities(c)[..., :2], jnp.zeros(c.shape[:2])))
    planner = make_planner(model, SMALL)
    with pytest.raises(ValueError, match="planning protocol"):
        planner(planner.init(), {}, jnp.ones(2), jax.random.key(0))
    with pytest.raises(ValueError, match="PlanningModel"):
        make_planner(object(), SMALL)


@pytest.mark.parametrize(
    "overrides, field",
    [
        ({"execute": "worst"}, "execute"),
        ({"population": 3}, "population"),
        ({"time_correlation": 1.0}, "time_correlation"),
        ({"command_low": (1.5, 0.0, 0.0)}, "range"),
        ({"temperature": 0.0}, "temperature"),
        ({"explore": 1.5}, "explore"),
        ({"unsafe_plan": "pray"}, "unsafe_plan"),
    ],
)
def test_bad_planner_config_is_rejected(overrides, field):
    with pytest.raises(ValueError, match=field):
        MPPIConfig(**overrides)


def test_bench_reports_every_case(tmp_path):
    from fdm_jax.plan.bench import PlanBenchConfig, bench_plan

    cfg = PlanBenchConfig(populations=(16, 32), iterations=(1,), calls=2)
    result = bench_plan(constant_velocity_model(), tmp_path / "bench.json", cfg)
    rows = result["plan"]
    assert [(r["population"], r["shared_encoding"]) for r in rows] == [(16, True), (16, False), (32, True), (32, False)]
    for row in rows:
        assert set(row) == {"population", "iterations", "shared_encoding", "latency_ms_median", "compile_s"}
        assert row["latency_ms_median"] > 0 and row["compile_s"] > 0
    assert (tmp_path / "bench.json").exists()
