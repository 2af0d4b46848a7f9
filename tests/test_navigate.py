"""The navigation benchmark: the planner in the real closed loop (mujoco backend), episode metrics on
constructed episodes, batching and replay determinism, the online observation against the training
windows, planner-generated data and the command's input checks."""

import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from fdm_jax.data import windows
from fdm_jax.plan import closed_loop as L
from fdm_jax.plan import driven as D
from fdm_jax.plan import episodes as E
from fdm_jax.plan import mppi, observe
from fdm_jax.plan import navigate as N
from fdm_jax.plan import planners as P
from fdm_jax.plan.heuristic import heuristic_mppi_config, heuristic_model
from fdm_jax.plan.model import planning_model_from_kim
from fdm_jax.sim.rollout import COMMAND_HOLD_TICKS, Simulator
from fdm_jax.terrain.grid import World

RES = 0.05
WALL_HALF_LENGTH = 1.0
MPPI = heuristic_mppi_config(mppi.MPPIConfig(population=128))
BENCH = E.BenchmarkConfig()


def _wall_world() -> World:
    """12 m of flat ground with a 1 m high, 0.2 m thick wall across x = 0 for |y| <= 1 m."""
    n = int(12.0 / RES) + 1
    heights = np.zeros((n, n), np.float32)
    axis = World.from_heights(heights, RES).origin[0] + RES * np.arange(n)
    heights[np.ix_(np.abs(axis) <= WALL_HALF_LENGTH, np.abs(axis) <= 0.1)] = 1.0
    return World.from_heights(heights, RES, name="wall")


START = np.array([[-2.0, -0.2], [-2.0, 0.2]])
GOAL = START + np.array([4.0, 0.0])


def _keys(n, seed=0):
    return jax.vmap(lambda i: jax.random.fold_in(jax.random.key(seed), i))(jnp.arange(n))


@pytest.fixture(scope="module")
def sim():
    return Simulator("quadruped_scripted", _wall_world(), backend="mujoco")


@pytest.fixture(scope="module")
def loop(sim):
    return L.ClosedLoop(sim, L.planning_policy(heuristic_model(), MPPI), BENCH.replan_ticks)


@pytest.fixture(scope="module")
def around_the_wall(loop):
    """Two episodes with the wall between start and goal, run as one batch."""
    return E.run_episodes(loop, heuristic_model(), MPPI, START, np.zeros(2), GOAL, _keys(2), BENCH)


def test_planner_steers_around_the_wall_to_the_goal(around_the_wall):
    results, run = around_the_wall
    assert not results.failed.any()
    x, y = run.records["pos_world"][..., 0], run.records["pos_world"][..., 1]
    assert np.all(x[:, -1] > 1.0), "each robot got past the wall"
    beside = np.abs(x) < 0.3
    assert np.all(np.where(beside, np.abs(y), np.inf).min(axis=1) > WALL_HALF_LENGTH), "and went round it"
    final_distance = np.linalg.norm(run.records["pos_world"][:, -1, :2] - GOAL, axis=-1)
    assert np.all(final_distance < 1.0) and results.success.any()
    assert np.all(results.path_length > 4.0 - BENCH.success_radius_m)


def test_without_the_risk_term_the_planner_walks_into_the_wall(loop):
    blind = P.without_risk(MPPI)
    blind_loop = L.ClosedLoop(loop.sim, L.planning_policy(heuristic_model(), blind), BENCH.replan_ticks)
    results, _ = E.run_episodes(blind_loop, heuristic_model(), blind, START, np.zeros(2), GOAL, _keys(2), BENCH)
    assert results.failed.all() and not results.success.any()


def test_an_episode_alone_runs_as_in_the_batch(loop, around_the_wall):
    """Episode 1 alone for 4 s follows its batched run: its keys are its own, and batching changes only
    float rounding (the compiled tick of 1 env rounds like that of 2 to about 1e-12 at first), which the
    closed loop grows to about 1e-6 m in 4 s."""
    _, batch_run = around_the_wall
    short = dataclasses.replace(BENCH, timeout_s=4.0)
    _, alone_run = E.run_episodes(loop, heuristic_model(), MPPI, START[1:], np.zeros(1), GOAL[1:],
                                  _keys(2)[1:], short)
    ticks = short.timeout_ticks  # the last record's command is only a repeat (no planning event after it)
    for name in ("pos_world", "yaw", "command", "failed"):
        np.testing.assert_allclose(alone_run.records[name][0, :ticks], batch_run.records[name][1, :ticks],
                                   atol=1e-4, err_msg=name)


def test_replaying_a_planning_event_gives_the_executed_command(loop, around_the_wall):
    _, run = around_the_wall
    for env, event in ((0, 0), (1, 3), (0, 20)):
        command, info = loop.replay(heuristic_model().params, run, _keys(2), env, event)
        np.testing.assert_allclose(command, run.records["command"][env, event * BENCH.replan_ticks], atol=1e-5)
        assert info.pose.shape == (MPPI.population, MPPI.horizon, 4)


def test_mjx_closed_loop_scan_matches_the_mujoco_loop(loop, around_the_wall):
    _, host_run = around_the_wall
    mjx_loop = L.ClosedLoop(Simulator("quadruped_scripted", _wall_world(), backend="mjx"), loop.policy,
                            BENCH.replan_ticks, chunk_events=2)
    short = dataclasses.replace(BENCH, timeout_s=0.2)  # two planning events, one compiled chunk
    _, run = E.run_episodes(mjx_loop, heuristic_model(), MPPI, START, np.zeros(2), GOAL, _keys(2), short)
    ticks = short.timeout_ticks
    np.testing.assert_allclose(run.records["command"][:, 0], host_run.records["command"][:, 0], atol=1e-5)
    np.testing.assert_allclose(run.records["pos_world"], host_run.records["pos_world"][:, :ticks + 1], atol=0.01)
    command, _ = mjx_loop.replay(heuristic_model().params, run, _keys(2), 1, 1)
    np.testing.assert_allclose(command, run.records["command"][1, BENCH.replan_ticks], atol=1e-5)


def test_online_observation_equals_the_training_window(sim, around_the_wall):
    """The planner sees at tick t exactly what a dataset window starting at t holds."""
    _, run = around_the_wall
    env, t0 = 1, 50
    history = L.history_at(run.records, env, t0)
    online = jax.jit(observe.observation_from_history)(history, sim.grid)
    cfg = windows.WindowConfig()
    window = windows.cut_windows(run.records, np.array([env]), np.array([t0]), cfg)
    sensed = windows.sense_windows(sim.grid, run.records["pos_world"][[env], t0], run.records["yaw"][[env], t0])
    for name in ("history_state", "history_proprio", "history_base_vel"):
        np.testing.assert_allclose(online[name], window[name][0], atol=1e-5, err_msg=name)
    for name in ("height_scan", "lidar"):
        np.testing.assert_allclose(online[name], sensed[name][0], atol=1e-4, err_msg=name)


def test_a_standing_observation_is_what_the_loop_plans_from_first(sim, around_the_wall):
    _, run = around_the_wall
    first = jax.jit(observe.observation_from_history)(L.history_at(run.records, 1, 0), sim.grid)
    standing = observe.standing_observation(sim, START[1], 0.0)
    assert set(standing) == set(first)
    for name in first:
        np.testing.assert_allclose(standing[name], first[name], atol=1e-5, err_msg=name)


def test_history_buffer_starts_standing_and_shifts():
    record = jax.tree.map(jnp.asarray, dict(a=np.array([1.0, 2.0])))
    buffer = observe.init_history(record)
    assert buffer["a"].shape == (19, 2)
    pushed = observe.push_record(buffer, dict(a=jnp.array([3.0, 4.0])))
    np.testing.assert_array_equal(pushed["a"][-1], [3.0, 4.0])
    np.testing.assert_array_equal(pushed["a"][:-1], np.broadcast_to([1.0, 2.0], (18, 2)))


def _records(xy: np.ndarray, failed_from=None):
    """Records of envs at positions xy [N, T, 2] (base velocity: the finite difference, facing +x);
    failed_from: per-env first failed tick (or None)."""
    n, t = xy.shape[:2]
    fail = np.full(n, t) if failed_from is None else np.asarray(failed_from)
    velocity = np.gradient(xy, 0.02, axis=1)
    return {"pos_world": np.concatenate([xy, np.zeros((n, t, 1))], axis=-1),
            "base_vel": np.concatenate([velocity, np.zeros((n, t, 4))], axis=-1),
            "failed": np.arange(t)[None] >= fail[:, None], "valid": np.ones((n, t), bool)}


def test_episode_results_and_metrics_on_constructed_episodes():
    # Four envs walking +x at 0.02 m per tick from x = 0 towards a goal at x = 2 (reached, within 0.5 m,
    # at tick 76); env 1 fails at tick 40, env 2 stands still (time-out), env 3 fails on its arrival tick.
    t = BENCH.timeout_ticks + 1
    ticks = np.arange(t)
    walk = np.stack([0.02 * ticks, np.zeros(t)], axis=-1)
    xy = np.stack([walk, walk, np.zeros_like(walk), walk])
    goal = np.tile([2.0, 0.0], (4, 1))
    results = E.episode_results(_records(xy, failed_from=[t, 40, t, 76]), goal, BENCH)
    np.testing.assert_array_equal(results.success, [True, False, False, False])
    np.testing.assert_array_equal(results.failed, [False, True, False, True])
    np.testing.assert_allclose(results.path_time, [76 * 0.02, 40 * 0.02, BENCH.timeout_s, 76 * 0.02])
    np.testing.assert_allclose(results.path_length, [76 * 0.02, 40 * 0.02, 0.0, 76 * 0.02], atol=1e-6)
    metrics = E.benchmark_metrics(results)
    assert metrics["episodes"] == 4 and metrics["success_rate"] == 0.25
    assert metrics["failure_rate"] == 0.5 and metrics["timeout_rate"] == 0.25
    # The time-out (episode 2) stood still 2 m from its goal: not near it, speed 0.
    assert metrics["timeout_near_goal_rate"] == 0.0 and metrics["timeout_mean_speed"] == 0.0
    np.testing.assert_allclose(results.final_distance[[0, 2]], [0.48, 2.0], atol=1e-5)
    assert metrics["mpl_success"] == pytest.approx(1.52) and metrics["mpt_success"] == pytest.approx(1.52)
    assert metrics["mpl_all"] == pytest.approx((1.52 + 0.8 + 0.0 + 1.52) / 4)
    assert metrics["mpt_all"] == pytest.approx((1.52 + 0.8 + 20.0 + 1.52) / 4)
    assert set(metrics) == set(N.METRIC_KEYS)


def test_slow_arrival_condition_waits_for_the_robot_to_brake():
    # Walking at 1 m/s for 1.5 m, then braking by 0.05 m/s per tick: within 0.5 m of the goal (x = 2.01)
    # from tick 76, slower than 0.3 m/s only from tick 89 on.
    t = BENCH.timeout_ticks + 1
    speed = np.concatenate([np.ones(75), np.maximum(1.0 - 0.05 * np.arange(1, t - 74), 0.0)])
    x = np.concatenate([[0.0], np.cumsum(speed[:-1] * 0.02)])
    xy = np.stack([x, np.zeros(t)], axis=-1)[None]
    goal = np.array([[2.01, 0.0]])
    fast = E.episode_results(_records(xy), goal, BENCH)
    slow = E.episode_results(_records(xy), goal, dataclasses.replace(BENCH, arrival_speed_mps=0.3))
    assert fast.success[0] and slow.success[0]
    assert fast.path_time[0] == pytest.approx(76 * 0.02)
    assert slow.path_time[0] == pytest.approx(89 * 0.02)
    never_slow = dataclasses.replace(BENCH, arrival_speed_mps=0.3)
    walking_past = E.episode_results(_records(np.stack([0.02 * np.arange(t), np.zeros(t)], -1)[None]), goal,
                                     never_slow)
    assert not walking_past.success[0] and not walking_past.failed[0]


def test_metrics_without_success_report_none():
    results = E.EpisodeResults(np.zeros(2, bool), np.ones(2, bool), np.ones(2), np.full(2, 3.0), np.ones(2))
    metrics = E.benchmark_metrics(results)
    assert metrics["success_rate"] == 0.0 and metrics["mpl_success"] is None and metrics["mpt_success"] is None
    assert metrics["mpl_all"] == 1.0 and metrics["mpt_all"] == 3.0


def test_goal_jitter_stays_in_the_paper_box_and_is_seeded():
    goals = np.zeros((500, 2))
    a = E.jittered_goals(goals, np.random.default_rng(3), BENCH)
    assert np.all(np.abs(a) <= [0.4, 0.1]) and np.abs(a).max(axis=0) == pytest.approx([0.4, 0.1], abs=0.01)
    np.testing.assert_array_equal(a, E.jittered_goals(goals, np.random.default_rng(3), BENCH))


def test_planner_commands_rollout_gives_collection_records(sim):
    records = D.planner_commands_rollout(sim, heuristic_model(), MPPI, jax.random.key(1), n_envs=2, seconds=1.0)
    expected = {"pos_world", "yaw", "proprio", "collision", "failed", "valid", "unstable", "energy", "base_vel", "command",
                "episode"}
    assert set(records) == expected
    assert all(v.shape[:2] == (2, 51) for v in records.values())
    command = records["command"]
    # Replanned once per command hold, so every window step holds the command the robot executed.
    np.testing.assert_array_equal(command[:, :COMMAND_HOLD_TICKS], np.repeat(command[:, :1], COMMAND_HOLD_TICKS, 1))
    assert np.abs(command[:, 0]).sum() > 0, "the planner moves the robots towards their goals"


def test_kim_adapter_predicts_as_the_model():
    from fdm_jax.models.kim import KimConfig, KimFDM, predictions

    module = KimFDM(KimConfig())
    shapes = {"history_state": (10, 5), "history_base_vel": (10, 6), "lidar": (360,)}
    rng = np.random.default_rng(0)
    obs = {k: rng.normal(size=s).astype(np.float32) for k, s in shapes.items()}
    commands = rng.normal(size=(4, 10, 3)).astype(np.float32)
    variables = module.init(jax.random.key(0), obs["history_state"][None], obs["history_base_vel"][None],
                            obs["lidar"][None], commands[:1])
    model = planning_model_from_kim(module, variables, shapes)
    pose, prob = mppi.rollout(model, model.params, obs, jnp.asarray(commands))
    batch = {k: np.repeat(v[None], 4, axis=0) for k, v in obs.items()}
    want_pose, want_prob = predictions(module.apply(variables, batch["history_state"], batch["history_base_vel"],
                                                    batch["lidar"], commands))
    np.testing.assert_allclose(pose, want_pose, atol=1e-5)
    np.testing.assert_allclose(prob, want_prob, atol=1e-6)
    assert P.kim_mppi_config(mppi.MPPIConfig()).population == 256


def _args(tmp_path, **overrides):
    return dataclasses.replace(N.NavigateArgs(world="nav2d", planner="heuristic", out=tmp_path, episodes=2,
                                              batch_envs=2, progress=False), **overrides)


@pytest.mark.parametrize("overrides, message", [
    ({"world": "nav4d"}, "unknown world 'nav4d'"),
    ({"planner": "astar"}, "unknown planner 'astar'"),
    ({"episodes": 0}, "--episodes must be a positive integer"),
    ({"episodes": -3}, "--episodes must be a positive integer"),
    ({"batch_envs": 0}, "--batch-envs must be a positive integer"),
    ({"planner": "fdm"}, "needs --run"),
    ({"run": "some/run"}, "leave out --run"),
    ({"backend": "gpu"}, "unknown backend"),
    ({"risk_threshold": 1.0}, "--risk-threshold must be a probability"),
    ({"arrival_speed": 0.0}, "--arrival-speed must be a positive speed"),
    ({"risk_steps": 0}, "--risk-steps must be a positive integer"),
    ({"risk_grade": -1.0}, "--risk-grade must be a cost >= 0"),
    ({"fitted_threshold": True}, "--fitted-threshold takes the threshold of a trained run"),
    ({"oracle_perturbation": 1e-3}, "--oracle-perturbation is for --planner oracle"),
    ({"oracle_clones": 4}, "--oracle-clones is for --planner oracle"),
    ({"planner": "oracle", "backend": "mujoco", "oracle_clones": 4}, "exact clones all do the same"),
    ({"oracle_clones": 0}, "--oracle-clones must be a positive integer"),
    ({"population": 0}, "--population must be a positive integer"),
    ({"iterations": 0}, "--iterations must be a positive integer"),
])
def test_bad_arguments_are_refused_before_any_work(tmp_path, overrides, message):
    with pytest.raises(ValueError, match=message):
        N.navigate_main(_args(tmp_path / "out", **overrides))
    assert not (tmp_path / "out").exists()


def test_a_sampling_seed_redraws_the_planner_on_the_same_tiles_and_goals(tmp_path):
    base = N.setup_benchmark(_args(tmp_path, seed=3))
    same = N.setup_benchmark(_args(tmp_path, seed=3, sampling_seed=3))
    other = N.setup_benchmark(_args(tmp_path, seed=3, sampling_seed=4))
    for bench in (same, other):
        np.testing.assert_array_equal(bench.goals, base.goals)
        np.testing.assert_array_equal(bench.tiles.start_xy, base.tiles.start_xy)
    key_data = lambda bench: np.asarray(jax.random.key_data(bench.keys))
    np.testing.assert_array_equal(key_data(same), key_data(base))
    assert not np.array_equal(key_data(other), key_data(base))


def test_navigate_main_writes_metrics_report_and_plots(tmp_path):
    earlier = {"worlds": {"nav3d": {"fdm": dict.fromkeys(N.METRIC_KEYS, 0)}}, "runs": {}}
    (tmp_path / "metrics.json").write_text(json.dumps(earlier))
    short = dataclasses.replace(BENCH, timeout_s=1.0)
    metrics = N.navigate_main(_args(tmp_path, plot_episodes=1, population=16), short)
    row = metrics["worlds"]["nav2d"]["heuristic"]
    assert metrics["runs"]["nav2d"]["heuristic"]["population"] == 16
    assert set(row) == set(N.METRIC_KEYS) and row["episodes"] == 2
    assert row["success_rate"] == 0.0 and row["mpt_all"] == pytest.approx(1.0)  # 4 m is out of reach in 1 s
    assert metrics["worlds"]["nav3d"] == earlier["worlds"]["nav3d"], "earlier results are kept"
    assert json.loads((tmp_path / "metrics.json").read_text()) == metrics
    report = (tmp_path / "report.md").read_text()
    assert "| nav2d | heuristic | 2 |" in report and "| nav3d | fdm |" in report
    pngs = list(tmp_path.glob("episode_nav2d_heuristic_*.png"))
    assert len(pngs) == 1 and pngs[0].read_bytes()[:4] == b"\x89PNG"


@pytest.mark.parametrize("backend", ["mujoco", "mjx"])
def test_closed_loop_respawns_ended_envs_with_a_fresh_policy_state(backend):
    """Robots 0.3 m before the wall walk into it, restart 3 m back with the fresh policy state, walk on."""
    sim = Simulator("quadruped_scripted", _wall_world(), backend=backend)

    def forward(params, grid, state, history, key):
        return {"events": state["events"] + 1}, jnp.array([0.8, 0.0, 0.0]), ()

    loop = L.ClosedLoop(sim, forward, BENCH.replan_ticks, chunk_events=10)
    qpos, qvel = sim.standing(np.array([[-0.55, -0.5], [-0.55, 0.5]]), np.zeros(2))
    pool, _ = sim.standing(np.array([[-3.5, -0.5], [-3.5, 0.5]]), np.zeros(2))
    fresh = {"events": jnp.full(2, -100, jnp.int32)}
    result = loop.run(qpos, qvel, None, {"events": jnp.zeros(2, jnp.int32)}, _keys(2), 150,
                      respawn=pool[:, None], fresh_state=fresh)
    rec = result.records
    for env in range(2):
        fail_tick = int(rec["failed"][env].argmax())
        assert rec["failed"][env, fail_tick] and np.all(rec["episode"][env, fail_tick + 1:] == 1)
        np.testing.assert_allclose(rec["pos_world"][env, fail_tick + 1, 0], -3.5, atol=0.05)
        assert rec["pos_world"][env, -1, 0] > -3.4  # walked on from the restart
        # The history a replay rebuilds just after the restart is the restarted buffer's, not the ticks before.
        event_tick = -(-(fail_tick + 1) // BENCH.replan_ticks) * BENCH.replan_ticks
        history = L.history_at(rec, env, event_tick)
        np.testing.assert_allclose(np.asarray(history.pos_world)[:, 0], -3.5, atol=0.3)
    # The policy state restarted from `fresh`: its event count went negative at the restart.
    assert np.all(np.asarray(result.decisions["events"])[-1] < 0)


def test_report_counts_success_by_tile_kind_and_on_the_tiles_the_oracle_solved():
    assert N.tile_label("stairs", 0.15) == "stairs < 0.2 m" and N.tile_label("ramp", 40.0) == "ramp >= 35 deg"
    assert N.tile_label("pillars", 3.0) == "pillars"
    episodes = {"kinds": ["stairs", "stairs", "ramp"], "params": [0.15, 0.35, 20.0]}
    row = dict.fromkeys(N.METRIC_KEYS, 0.5) | {"success_ci95": None, "episodes": 3}
    metrics = {"worlds": {"nav3d": {"fdm": row, "oracle": row}},
               "runs": {"nav3d": {"fdm": episodes | {"success": [True, False, True]},
                                  "oracle": episodes | {"success": [True, True, False]}}}}
    table = N.report_table(metrics)
    assert "| nav3d | fdm | 3 | 50.0 | 73.8 | 1/2 | 50.0 | 50.0 | 50 | 0.50 |" in table  # 1 of the oracle's 2 tiles
    kinds = N.kind_table(metrics)
    assert "| stairs >= 0.3 m | 0/1 | 1/1 |" in kinds and "| ramp < 25 deg | 1/1 | 0/1 |" in kinds
