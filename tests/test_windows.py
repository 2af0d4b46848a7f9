"""Windowing on constructed trajectories: indices, frames, frozen labels, selection rules."""

import numpy as np
import pytest

from fdm_jax.data import windows as W
from fdm_jax.geometry import pose_in_frame
from fdm_jax.robots import sensors
from fdm_jax.terrain.grid import World

CFG = W.WindowConfig()
DT = CFG.dt


def straight_line(n_envs=3, n_ticks=601, speed=1.0, heading=0.3, fail_tick=None, invalid_tick=None,
                  frozen=True):
    """Envs walking straight along `heading` (world) at `speed` m/s; env e starts at (e, -e).

    command[:, t] = (t, 0, 0) and proprio[:, t] = t mark each record's tick. fail_tick / invalid_tick:
    per-env ticks (or None) of the first failure / the end of the valid prefix. frozen=False keeps the
    records moving after a failure (to check the windows freeze labels themselves).
    """
    t = np.arange(n_ticks)
    fail = np.full(n_envs, n_ticks) if fail_tick is None else np.asarray(fail_tick)
    invalid = np.full(n_envs, n_ticks) if invalid_tick is None else np.asarray(invalid_tick)
    moving_t = np.minimum(t[None, :], fail[:, None]) if frozen else np.broadcast_to(t, (n_envs, n_ticks))
    dist = speed * DT * moving_t
    start = np.stack([np.arange(n_envs), -np.arange(n_envs)], axis=-1).astype(float)
    xy = start[:, None, :] + dist[..., None] * np.array([np.cos(heading), np.sin(heading)])
    pos = np.concatenate([xy, np.full((n_envs, n_ticks, 1), 0.5)], axis=-1).astype(np.float32)
    return {
        "pos_world": pos,
        "yaw": np.full((n_envs, n_ticks), heading, np.float32),
        "proprio": np.broadcast_to(t[None, :, None], (n_envs, n_ticks, 4)).astype(np.float32),
        "command": np.stack(np.broadcast_arrays(t[None, :], 0, 0), -1).repeat(n_envs, 0).astype(np.float32),
        "collision": (t[None, :] % 3 == 0).repeat(n_envs, 0),
        "failed": t[None, :] >= fail[:, None],
        "valid": t[None, :] < invalid[:, None],
        "energy": np.broadcast_to(0.1 * t, (n_envs, n_ticks)).astype(np.float32),
        "base_vel": np.broadcast_to(np.arange(6.0), (n_envs, n_ticks, 6)).astype(np.float32),
    }


def eligible_starts(traj, cfg):
    return W.eligible_starts(traj["failed"], traj["valid"], W.episodes_of(traj), cfg)


def respawned(traj, fail_tick: int, jump: float = 50.0):
    """traj with env 0 respawned (moved `jump` m along x) on the tick after its failure at fail_tick."""
    n_ticks = traj["failed"].shape[1]
    after = np.arange(n_ticks) > fail_tick
    traj = {k: v.copy() for k, v in traj.items()}
    traj["episode"] = np.zeros(traj["failed"].shape, np.int32)
    traj["episode"][0, after] = 1
    traj["failed"][0, after] = False
    traj["pos_world"][0, after, 0] += jump
    return traj


def test_config_derived_ticks():
    assert CFG.history_ticks == 18
    assert CFG.horizon_ticks == 250
    assert CFG.first_start == 25
    assert CFG.min_records == 276


def test_eligible_starts_on_command_boundaries_with_full_history_and_horizon():
    traj = straight_line(n_envs=1, n_ticks=601)
    ticks = np.flatnonzero(eligible_starts(traj, CFG)[0])
    np.testing.assert_array_equal(ticks, np.arange(25, 351, 25))


def test_no_start_at_or_after_failure_and_none_crossing_the_invalid_tail():
    traj = straight_line(n_envs=2, n_ticks=601, fail_tick=[300, 601], invalid_tick=[601, 480])
    eligible = eligible_starts(traj, CFG)
    failed_env = np.flatnonzero(eligible[0])
    ended_env = np.flatnonzero(eligible[1])
    # A failed env stays valid (frozen), so windows may end after its failure but not start there.
    np.testing.assert_array_equal(failed_env, np.arange(25, 300, 25))
    assert ended_env.max() + CFG.horizon_ticks < 480
    np.testing.assert_array_equal(ended_env, np.arange(25, 226, 25))


def test_history_and_future_indices_and_base_frame():
    heading = 1.2
    traj = straight_line(n_envs=3, heading=heading, speed=0.8)
    env, t0 = np.array([0, 2]), np.array([25, 100])
    w = W.cut_windows(traj, env, t0, CFG)
    hist = t0[:, None] - 2 * np.arange(9, -1, -1)
    steps = t0[:, None] + 25 * np.arange(1, 11)
    np.testing.assert_array_equal(w["history_proprio"][..., 0], hist)
    np.testing.assert_array_equal(w["commands"][..., 0], steps - 25)
    np.testing.assert_allclose(w["history_state"][..., 4], 0.1 * hist, rtol=1e-6)
    assert w["history_state"].shape[-1] == 5  # no contact flag: no window's history can hold a contact
    # Walking straight ahead: poses lie on the base x axis at t0, heading unchanged.
    np.testing.assert_allclose(w["future_pose"][..., 0], 0.8 * DT * (steps - t0[:, None]), atol=1e-4)
    np.testing.assert_allclose(w["history_state"][..., 0], 0.8 * DT * (hist - t0[:, None]), atol=1e-4)
    np.testing.assert_allclose(w["future_pose"][..., 1:], np.broadcast_to([0, 0, 1], (2, 10, 3)), atol=1e-5)
    np.testing.assert_allclose(w["history_state"][:, -1, :4], np.broadcast_to([0, 0, 0, 1], (2, 4)), atol=1e-6)
    np.testing.assert_array_equal(w["env_id"], env)
    np.testing.assert_array_equal(w["t0"], t0)
    np.testing.assert_allclose(w["pose_world_t0"][:, :2], traj["pos_world"][env, t0, :2])
    np.testing.assert_allclose(w["pose_world_t0"][:, 2], heading)
    assert w["history_base_vel"].shape == (2, 10, 6)
    assert w["future_failure"].dtype == bool and not w["future_failure"].any()


def test_future_pose_uses_the_shared_frame_change():
    """A turning robot: each future pose equals pose_in_frame of the record at that step."""
    traj = straight_line(n_envs=1)
    t = np.arange(traj["yaw"].shape[1])
    traj["yaw"] = (0.01 * t)[None].astype(np.float32)
    w = W.cut_windows(traj, np.array([0]), np.array([50]), CFG)
    steps = 50 + 25 * np.arange(1, 11)
    expected = pose_in_frame(traj["pos_world"][0, steps, :2], traj["yaw"][0, steps],
                                     traj["pos_world"][0, 50, :2], traj["yaw"][0, 50])
    np.testing.assert_allclose(w["future_pose"][0], np.asarray(expected), atol=1e-6)
    np.testing.assert_allclose(np.arctan2(w["future_pose"][0, :, 2], w["future_pose"][0, :, 3]),
                               0.01 * (steps - 50), atol=1e-5)


@pytest.mark.parametrize("frozen", [True, False])
def test_failure_labels_and_poses_frozen_from_the_first_failure(frozen):
    traj = straight_line(n_envs=1, fail_tick=[190], frozen=frozen)
    w = W.cut_windows(traj, np.array([0]), np.array([50]), CFG)
    steps = 50 + 25 * np.arange(1, 11)
    np.testing.assert_array_equal(w["future_failure"][0], steps >= 190)
    first = np.argmax(w["future_failure"][0])
    frozen_pose = w["future_pose"][0, first:]
    np.testing.assert_allclose(frozen_pose, np.broadcast_to(frozen_pose[0], frozen_pose.shape))
    np.testing.assert_allclose(frozen_pose[0, 0], DT * (190 - 50), atol=1e-4)


def test_failure_yields_windows_two_to_nine_steps_before_it():
    traj = straight_line(n_envs=2, fail_tick=[410, 601])
    cfg = W.WindowConfig(windows_per_env_s=0.0)
    env, t0 = W.select_windows(traj, cfg, np.random.default_rng(0))
    np.testing.assert_array_equal(env, 0)
    np.testing.assert_array_equal(t0, np.arange(200, 361, 25))  # 410 - t0 in [50, 225]


def test_random_starts_are_distinct_eligible_and_joined_with_failure_starts():
    traj = straight_line(n_envs=4, n_ticks=1001, fail_tick=[700, 1001, 1001, 1001])
    cfg = W.WindowConfig(windows_per_env_s=0.3)
    env, t0 = W.select_windows(traj, cfg, np.random.default_rng(1))
    keys = env * 1001 + t0
    assert len(np.unique(keys)) == len(keys)
    eligible = eligible_starts(traj, cfg)
    assert eligible[env, t0].all()
    pre_failure = set(range(475, 651, 25))
    assert pre_failure <= set(t0[env == 0].tolist())
    assert len(keys) >= round(0.3 * 4 * 20.0)
    again = W.select_windows(traj, cfg, np.random.default_rng(1))
    np.testing.assert_array_equal(again[1], t0)


def test_short_windows_capped_at_ten_percent():
    # Env 0..2 walk 1 m/s (5 m per window), env 3..7 creep at 0.1 m/s (0.5 m per window).
    fast = straight_line(n_envs=3, n_ticks=1001, speed=1.0)
    slow = straight_line(n_envs=5, n_ticks=1001, speed=0.1)
    traj = {k: np.concatenate([fast[k], slow[k]]) for k in fast}
    cfg = W.WindowConfig(windows_per_env_s=10.0)  # more than eligible: every eligible start drawn
    env, t0 = W.select_windows(traj, cfg, np.random.default_rng(2))
    short = env >= 3
    n_long = int((~short).sum())
    assert n_long == 3 * eligible_starts(fast, cfg)[0].sum()
    assert short.sum() == int(np.floor(0.1 * n_long / 0.9 + 1e-9))
    assert short.mean() <= 0.1


def test_cap_keeps_all_when_few_short():
    disp = np.array([0.5] + [2.0] * 20)
    keep = W.cap_short_windows(disp, CFG, np.random.default_rng(0))
    assert keep.all()
    keep = W.cap_short_windows(np.array([0.1, 0.2, 0.3]), CFG, np.random.default_rng(0))
    assert not keep.any()


def test_too_short_trajectory_gives_no_windows_with_the_right_shapes():
    traj = straight_line(n_envs=2, n_ticks=CFG.min_records - 1)
    env, t0 = W.select_windows(traj, CFG, np.random.default_rng(0))
    assert env.size == 0
    w = W.cut_windows(traj, env, t0, CFG)
    assert w["history_state"].shape == (0, 10, 5) and w["future_pose"].shape == (0, 10, 4)
    traj = straight_line(n_envs=2, n_ticks=CFG.min_records)
    env, t0 = W.select_windows(traj, W.WindowConfig(windows_per_env_s=10.0), np.random.default_rng(0))
    np.testing.assert_array_equal(t0, [25, 25])


def test_sense_windows_batches_match_single_calls():
    heights = np.zeros((61, 61), np.float32)
    heights[:, 40:] = 1.0  # a wall 1 m high at x >= 1 m
    grid = World.from_heights(heights, 0.1).grid()
    rng = np.random.default_rng(0)
    pos = np.concatenate([rng.uniform(-2, 0, (5, 2)), np.full((5, 1), 0.5)], axis=-1).astype(np.float32)
    yaw = rng.uniform(-np.pi, np.pi, 5).astype(np.float32)
    cfg = W.SensingConfig(batch=2)
    out = W.sense_windows(grid, pos, yaw, cfg)
    assert out["height_scan"].shape == (5, 60, 46) and out["lidar"].shape == (5, 360)
    for i in (0, 4):
        np.testing.assert_allclose(out["height_scan"][i], sensors.height_scan(grid, pos[i], yaw[i]), atol=1e-4)
        np.testing.assert_allclose(out["lidar"][i], sensors.lidar(grid, pos[i], yaw[i]), atol=1e-4)
    assert out["lidar"].min() < 0.3  # the wall is seen
    empty = W.sense_windows(grid, pos[:0], yaw[:0], cfg)
    assert empty["height_scan"].shape == (0, 60, 46) and empty["lidar"].shape == (0, 360)


def test_sense_windows_do_not_depend_on_how_the_calls_are_cut():
    """Nine windows in calls of 4, 4 and 1 (the last padded to the least power of two) are bit for bit the
    nine in one call padded to 16."""
    heights = np.zeros((61, 61), np.float32)
    heights[:, 40:] = 1.0
    grid = World.from_heights(heights, 0.1).grid()
    rng = np.random.default_rng(1)
    pos = np.concatenate([rng.uniform(-2, 0, (9, 2)), np.full((9, 1), 0.5)], axis=-1).astype(np.float32)
    yaw = rng.uniform(-np.pi, np.pi, 9).astype(np.float32)
    cut = W.sense_windows(grid, pos, yaw, W.SensingConfig(batch=4))
    whole = W.sense_windows(grid, pos, yaw, W.SensingConfig(batch=16))
    for name in whole:
        np.testing.assert_array_equal(cut[name], whole[name], err_msg=name)


def test_no_window_spans_a_respawn_and_labels_freeze_at_the_episode_failure():
    """Env 0 fails at tick 300 and restarts 50 m away at 301 (a second episode in the same slot)."""
    traj = respawned(straight_line(n_envs=1, n_ticks=1001, fail_tick=[300], frozen=False), fail_tick=300)
    ticks = np.flatnonzero(eligible_starts(traj, CFG)[0])
    first_episode, second_episode = ticks[ticks < 300], ticks[ticks > 300]
    np.testing.assert_array_equal(first_episode, np.arange(25, 300, 25))  # the failure covers their horizon
    # The second episode's windows need their history after the restart and their horizon in the run.
    np.testing.assert_array_equal(second_episode, np.arange(325, 751, 25))
    w = W.cut_windows(traj, np.array([0, 0]), np.array([200, 325]), CFG)
    steps = 200 + 25 * np.arange(1, 11)
    np.testing.assert_array_equal(w["future_failure"][0], steps >= 300)
    assert np.abs(w["future_pose"][0, :, 0]).max() < 3.0  # frozen where it failed, not 50 m away
    np.testing.assert_allclose(w["history_state"][1, :, 0], DT * (2 * np.arange(-9, 1)), atol=1e-4)
    assert not w["future_failure"][1].any()


def test_failure_windows_come_from_every_failing_episode():
    traj = respawned(straight_line(n_envs=1, n_ticks=1001, fail_tick=[300], frozen=False), fail_tick=300)
    traj["failed"][0, 800:] = True  # the second episode fails at 800
    cfg = W.WindowConfig(windows_per_env_s=0.0)
    _, t0 = W.select_windows(traj, cfg, np.random.default_rng(0))
    np.testing.assert_array_equal(t0, np.concatenate([np.arange(75, 251, 25), np.arange(575, 751, 25)]))
