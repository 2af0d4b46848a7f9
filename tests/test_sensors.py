"""Sensors on constructed height grids: the height scan and lidar see features where they are."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from fdm_jax import geometry
from fdm_jax.robots import sensors
from fdm_jax.terrain.grid import World

RES = 0.05
SCAN = sensors.HeightScanConfig()


def _grid(heights_fn, half=5.0, res=RES):
    """A square grid centred on the origin with heights_fn(x, y) at its vertices."""
    n = int(round(2 * half / res)) + 1
    coords = -half + res * np.arange(n)
    xx, yy = np.meshgrid(coords, coords)
    return World.from_heights(heights_fn(xx, yy).astype(np.float32), res).grid()


@pytest.fixture(scope="module")
def scan_fn():
    return jax.jit(sensors.height_scan)


@pytest.fixture(scope="module")
def lidar_fn():
    return jax.jit(sensors.lidar, static_argnames="cfg")


def test_scan_points_layout():
    pts = sensors.scan_points_base()
    assert pts.shape == (60, 46, 2) == SCAN.shape + (2,)
    np.testing.assert_allclose(pts[0, 0], (-0.5, -2.95), atol=1e-6)
    np.testing.assert_allclose(pts[-1, -1], (4.0, 2.95), atol=1e-6)
    assert np.all(np.diff(pts[:, 0, 1]) > 0) and np.all(np.diff(pts[0, :, 0]) > 0)


def test_scan_step_ahead_in_the_right_column(scan_fn):
    # Robot at (0.3, -0.2), facing +x, base 0.6 m up; a 0.3 m step starts 2.0 m ahead of it.
    grid = _grid(lambda x, y: np.where(x >= 2.3 - 1e-6, 0.3, 0.0))
    scan = np.asarray(scan_fn(grid, jnp.array([0.3, -0.2, 0.6]), 0.0))
    col_at_2m = 25  # x = -0.5 + 25 * 0.1
    np.testing.assert_allclose(scan[:, :col_at_2m], 0.0 + 0.5 - 0.6, atol=1e-4)
    np.testing.assert_allclose(scan[:, col_at_2m:], 0.3 + 0.5 - 0.6, atol=1e-4)


def test_scan_rows_increase_towards_the_left_and_turn_with_yaw(scan_fn):
    # Facing +y (yaw 90 deg): ahead is world +y, the robot's left is world -x.
    grid = _grid(lambda x, y: np.where((y >= 2.0 - 1e-6) | (x <= -1.0 + 1e-6), 0.3, 0.0))
    scan = np.asarray(scan_fn(grid, jnp.array([0.0, 0.0, 0.6]), math.pi / 2))
    low, high = -0.1, 0.2
    row_left_1m = 40  # y = -2.95 + 40 * 0.1 = 1.05; row 39 is at 0.95
    col_ahead_2m = 25
    np.testing.assert_allclose(scan[:row_left_1m, :col_ahead_2m], low, atol=1e-4)
    np.testing.assert_allclose(scan[row_left_1m:, :], high, atol=1e-4)
    np.testing.assert_allclose(scan[:, col_ahead_2m:], high, atol=1e-4)


def test_scan_diagonal_step_at_arbitrary_yaw(scan_fn):
    yaw, pos, dist = math.radians(30), np.array([0.4, -0.3]), 1.5
    heading = np.array([math.cos(yaw), math.sin(yaw)])
    grid = _grid(lambda x, y: np.where((x - pos[0]) * heading[0] + (y - pos[1]) * heading[1] >= dist, 0.3, 0.0),
                 half=6.0, res=0.02)
    scan = np.asarray(scan_fn(grid, jnp.array([*pos, 0.6]), yaw))
    col = 20  # x = 1.5 in the base frame; bilinear smears the edge by under a cell, far less than 0.1 m
    np.testing.assert_allclose(scan[:, :col], -0.1, atol=1e-4)
    np.testing.assert_allclose(scan[:, col + 1:], 0.2, atol=1e-4)


def test_scan_clips_and_marks_unknown_terrain(scan_fn):
    grid = _grid(lambda x, y: np.where(x > 1.0, 3.0, np.where(x < -0.2, -2.0, 0.0)))
    scan = np.asarray(scan_fn(grid, jnp.array([0.0, 0.0, 0.6]), 0.0))
    assert np.all(scan[:, 0] == SCAN.clip[0])  # x = -0.5: a hole, clipped at -1
    assert np.all(scan[:, -1] == SCAN.clip[1])  # x = 4.0: a wall, clipped at 1.5
    # Near the grid's +y edge (y = 5), rows beyond it read no-hit although the terrain there is flat.
    scan = np.asarray(scan_fn(_grid(lambda x, y: 0 * x), jnp.array([0.0, 3.0, 0.6]), 0.0))
    ys = 3.0 + sensors.scan_points_base()[:, 0, 1]
    np.testing.assert_allclose(scan[ys <= 4.99], -0.1, atol=1e-4)
    assert np.all(scan[ys > 5.01] == SCAN.no_hit)


WALL_X = 3.0


def _ramp_hit(foot, top, height, ray_z):
    """Where the bilinear ramp between a low vertex at ``foot`` and a high one at ``top`` reaches ray_z."""
    return foot + (top - foot) * ray_z / height


def test_lidar_wall_ahead_at_every_angle(lidar_fn):
    grid = _grid(lambda x, y: np.where(x >= WALL_X - 1e-6, 2.0, 0.0))
    out = np.asarray(lidar_fn(grid, jnp.array([0.0, 0.0, 0.5]), 0.0))
    assert out.shape == (360,)
    x_hit = _ramp_hit(WALL_X - RES, WALL_X, 2.0, 0.5)
    angles = np.radians(np.arange(360))
    front = np.r_[0:46, 315:360]
    np.testing.assert_allclose(out[front] * 10.0, x_hit / np.cos(angles[front]), atol=0.01)
    assert np.all(out[100:261] == 1.0)  # behind: the rays leave the grid without a hit


def test_lidar_turns_with_yaw_counter_clockwise(lidar_fn):
    # Facing +y from (1, -1): a wall ahead at y >= 2 and one on the robot's left at x <= -3.
    grid = _grid(lambda x, y: np.where((y >= 2.0 - 1e-6) | (x <= -3.0 + 1e-6), 2.0, 0.0))
    out = np.asarray(lidar_fn(grid, jnp.array([1.0, -1.0, 0.5]), math.pi / 2)) * 10.0
    assert out[0] == pytest.approx(_ramp_hit(1.95, 2.0, 2.0, 0.5) + 1.0, abs=0.01)
    assert out[90] == pytest.approx(1.0 - _ramp_hit(-2.95, -3.0, 2.0, 0.5), abs=0.01)
    assert out[270] == 10.0  # the right side is open up to the grid's edge


def test_lidar_sees_only_what_reaches_ray_height(lidar_fn):
    grid = _grid(lambda x, y: np.where(np.hypot(x - 2.0, y) < 0.5, 0.3, 0.0))  # a 0.3 m disc, 1.5 m away
    pos = jnp.array([0.0, 0.0, 0.5])
    assert np.all(np.asarray(lidar_fn(grid, pos, 0.0)) == 1.0)
    low = np.asarray(lidar_fn(grid, pos, 0.0, cfg=sensors.LidarConfig(height_offset=-0.35)))
    assert low[0] * 10.0 == pytest.approx(1.5, abs=RES)
    assert low[180] == 1.0


def test_lidar_batches_under_vmap(lidar_fn):
    grid = _grid(lambda x, y: np.where(x >= WALL_X - 1e-6, 2.0, 0.0))
    pos = jnp.array([[0.0, 0.0, 0.5], [1.0, 0.0, 0.5]])
    out = jax.vmap(lidar_fn, in_axes=(None, 0, None))(grid, pos, 0.0)
    x_hit = _ramp_hit(WALL_X - RES, WALL_X, 2.0, 0.5)
    np.testing.assert_allclose(out[:, 0] * 10.0, [x_hit, x_hit - 1.0], atol=0.01)


def test_base_kinematics_level_and_turned():
    qpos = jnp.concatenate([jnp.array([1.0, 2.0, 0.5]), geometry.yaw_quat(math.pi / 2), jnp.zeros(12)])
    qvel = jnp.concatenate([jnp.array([1.0, 0.0, 0.2, 0.1, -0.2, 0.3]), jnp.zeros(12)])
    base = sensors.base_kinematics(qpos, qvel)
    assert float(base.yaw) == pytest.approx(math.pi / 2, abs=1e-6)
    np.testing.assert_allclose(base.projected_gravity, (0, 0, -1), atol=1e-6)
    np.testing.assert_allclose(base.lin_vel_base, (0.0, -1.0, 0.2), atol=1e-6)  # world +x is the base's right
    np.testing.assert_allclose(base.ang_vel_base, (0.1, -0.2, 0.3))
    np.testing.assert_allclose(base.pos_world, (1.0, 2.0, 0.5))


def test_base_kinematics_rolled():
    roll = math.pi / 2  # left side up: the base y axis points up
    qpos = jnp.array([0.0, 0.0, 0.5, math.cos(roll / 2), math.sin(roll / 2), 0.0, 0.0])
    base = sensors.base_kinematics(qpos, jnp.zeros(6))
    np.testing.assert_allclose(base.projected_gravity, (0.0, -1.0, 0.0), atol=1e-6)
    np.testing.assert_allclose(base.rot_world_from_base[:, 1], (0.0, 0.0, 1.0), atol=1e-6)


def test_proprioception_layout():
    base = sensors.base_kinematics(jnp.array([0.0, 0.0, 0.5, 1.0, 0.0, 0.0, 0.0]),
                                   jnp.array([0.5, 0.0, 0.0, 0.0, 0.0, 0.7]))
    j = 12
    parts = [jnp.full(j, v) for v in (1.0, 2.0, 3.0, 4.0)]
    obs = sensors.proprioception(base, parts[0], parts[1], jnp.array([0.9, 0.1, -0.2]), parts[2], parts[3])
    assert obs.shape == (60,) == (sensors.proprio_dim(j),)
    np.testing.assert_allclose(obs[:12], [0.9, 0.1, -0.2, 0, 0, -1, 0.5, 0, 0, 0, 0, 0.7], atol=1e-6)
    for k in range(4):
        assert np.all(obs[12 + k * j:12 + (k + 1) * j] == k + 1)


def test_pose_in_frame():
    ref_xy, ref_yaw = jnp.array([1.0, 2.0]), math.pi / 2
    xy = jnp.array([[1.0, 3.0], [0.0, 2.0]])  # 1 m ahead of the reference, 1 m to its left
    yaw = jnp.array([math.pi / 2, math.pi])
    out = geometry.pose_in_frame(xy, yaw, ref_xy, ref_yaw)
    np.testing.assert_allclose(out, [[1.0, 0.0, 0.0, 1.0], [0.0, 1.0, 1.0, 0.0]], atol=1e-6)
    batched = geometry.pose_in_frame(jnp.zeros((5, 7, 2)), jnp.zeros((5, 7)), ref_xy, ref_yaw)
    assert batched.shape == (5, 7, 4)


def test_energy():
    assert float(sensors.energy(jnp.array([1.0, -2.0]))) == pytest.approx(5e-3)


def test_bad_scan_config_is_refused():
    with pytest.raises(ValueError, match="x_range"):
        sensors.HeightScanConfig(x_range=(1.0, 0.0))
