"""The heuristic baseline: the traversability map from a height scan, the footprint check, the planner."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from fdm_jax.geometry import integrate_velocities as _integrate
from fdm_jax.models.integrate import PREDICTION_DT_S
from fdm_jax.plan import MPPIConfig, make_planner
from fdm_jax.plan.heuristic import (
    TraversabilityConfig,
    footprint_on_untraversable,
    heuristic_model,
    heuristic_mppi_config,
    slope,
    step_height,
    untraversable_cells,
)
from fdm_jax.geometry import pose_in_frame
from fdm_jax.robots.sensors import scan_points_base


def integrate_velocities(vel_base, dt=PREDICTION_DT_S):
    return _integrate(vel_base, dt)

CFG = TraversabilityConfig()
POINTS = scan_points_base(CFG.scan)  # [60, 46, 2] (x, y) of each cell, robot frame
FLAT = -0.05  # terrain z + 0.5 - base z for a base 0.55 m above flat ground


def scan_with(mask, height):
    """A flat height scan with `height` added where mask [60, 46] is True."""
    return jnp.asarray(np.where(mask, FLAT + height, FLAT).astype(np.float32))


def box(x_range, y_range):
    """[60, 46] bool: the scan cells inside an axis-aligned rectangle of the robot frame."""
    x, y = POINTS[..., 0], POINTS[..., 1]
    return (x >= x_range[0]) & (x <= x_range[1]) & (y >= y_range[0]) & (y <= y_range[1])


def test_flat_ground_is_traversable_everywhere():
    assert not np.asarray(untraversable_cells(jnp.full((60, 46), FLAT), CFG)).any()


@pytest.mark.parametrize("degrees", [10.0, 20.0, 40.0])
def test_slope_of_a_ramp_is_its_angle(degrees):
    ramp = jnp.asarray(FLAT + np.tan(np.radians(degrees)) * POINTS[..., 0])
    angle = np.degrees(np.asarray(slope(ramp, CFG)))
    np.testing.assert_allclose(angle, degrees, atol=0.1)
    assert np.asarray(untraversable_cells(ramp, CFG)).any() == (degrees > np.degrees(CFG.max_slope_rad))


def test_a_wall_is_untraversable_at_its_edges_and_far_ground_is_not():
    wall = box((2.0, 2.5), (-1.0, 1.0))
    scan = scan_with(wall, 1.0)
    blocked = np.asarray(untraversable_cells(scan, CFG))
    edge = POINTS[..., 0] == POINTS[..., 0][np.nonzero(wall)].min()
    assert blocked[edge & wall].all()
    far = (np.abs(POINTS[..., 1]) > 1.5) | (POINTS[..., 0] < 1.5)
    assert not blocked[far].any()
    assert float(np.asarray(step_height(scan, CFG)).max()) == pytest.approx(1.0)


def test_a_low_step_is_traversable_and_a_high_one_is_not():
    step = POINTS[..., 0] >= 2.0  # a terrace: its top is flat, only the edge matters
    low = np.asarray(untraversable_cells(scan_with(step, 0.1), TraversabilityConfig(max_slope_rad=1.5)))
    high = np.asarray(untraversable_cells(scan_with(step, 0.4), TraversabilityConfig(max_slope_rad=1.5)))
    assert not low.any()
    assert high.any() and not high[POINTS[..., 0] > 2.3].any()


def test_cells_without_a_hit_are_untraversable():
    unknown = box((3.0, 4.0), (-3.0, 3.0))
    scan = jnp.where(jnp.asarray(unknown), CFG.scan.no_hit, FLAT)
    assert np.asarray(untraversable_cells(scan, CFG))[unknown].all()


def pose(x, y, yaw):
    return jnp.array([x, y, np.sin(yaw), np.cos(yaw)], jnp.float32)


def test_the_footprint_turns_with_the_yaw():
    # A single blocked cell at y = 0.35 m, 0.33 m left of a pose at (2, 0.02): beyond the 0.25 m half width
    # when facing +x, within the 0.4 m half length when facing +y.
    blocked = np.zeros((60, 46), bool)
    blocked[np.argmin(np.abs(POINTS[:, 0, 1] - 0.35)), np.argmin(np.abs(POINTS[0, :, 0] - 2.0))] = True
    blocked = jnp.asarray(blocked)
    facing_x = footprint_on_untraversable(blocked, pose(2.0, 0.02, 0.0), CFG)
    facing_y = footprint_on_untraversable(blocked, pose(2.0, 0.02, np.pi / 2), CFG)
    assert not bool(facing_x) and bool(facing_y)


def test_footprints_outside_the_scan_are_not_blocked():
    blocked = jnp.ones((60, 46), bool)
    assert not bool(footprint_on_untraversable(blocked, pose(6.0, 0.0, 0.0), CFG))
    assert bool(footprint_on_untraversable(blocked, pose(3.9, 0.0, 0.0), CFG))


WALL_X, WALL_Y = (2.0, 2.6), (-1.0, 1.0)
GOAL_WORLD = jnp.array([4.0, 0.0])


def in_wall(xy):
    return (xy[..., 0] >= WALL_X[0]) & (xy[..., 0] <= WALL_X[1]) & (xy[..., 1] >= WALL_Y[0]) & (xy[..., 1] <= WALL_Y[1])


def scan_at(pose_world):
    """The height scan of a robot at pose_world (x, y, yaw) in a flat world with a 1 m high wall."""
    c, s = jnp.cos(pose_world[2]), jnp.sin(pose_world[2])
    points = jnp.asarray(POINTS)
    x = pose_world[0] + c * points[..., 0] - s * points[..., 1]
    y = pose_world[1] + s * points[..., 0] + c * points[..., 1]
    return jnp.where(in_wall(jnp.stack([x, y], axis=-1)), FLAT + 1.0, FLAT)


def advance(pose_world, command):
    """The toy world moves the robot exactly as constant velocity predicts: one 0.5 s step of the command."""
    step = integrate_velocities(command[None])[0]
    c, s = jnp.cos(pose_world[2]), jnp.sin(pose_world[2])
    return pose_world + jnp.array([c * step[0] - s * step[1], s * step[0] + c * step[1], jnp.arctan2(step[2], step[3])])


def test_going_straight_at_a_wall_fails():
    model = heuristic_model(CFG)
    straight = jnp.tile(jnp.array([1.0, 0.0, 0.0]), (1, 10, 1))
    _, failure = model.forecast(None, model.encode(None, {"height_scan": scan_at(jnp.zeros(3))}), straight)
    assert float(failure.max()) == 1.0 and float(failure[0, 0]) == 0.0


def test_the_heuristic_planner_walks_around_a_wall_to_the_goal():
    cfg = heuristic_mppi_config(MPPIConfig(population=256, iterations=2))
    assert cfg.rewards.neighbours == 4
    planner = make_planner(heuristic_model(CFG), cfg)
    pose_world = jnp.zeros(3)
    state = planner.init()
    visited = []
    for key in jax.random.split(jax.random.key(1), 40):
        goal = pose_in_frame(GOAL_WORLD, 0.0, pose_world[:2], pose_world[2])[:2]
        if float(jnp.linalg.norm(goal)) < 0.3:
            break
        state, command, _ = planner(state, {"height_scan": scan_at(pose_world)}, goal, key)
        pose_world = advance(pose_world, command)
        visited.append(np.asarray(pose_world[:2]))
    visited = np.array(visited)
    assert not np.asarray(in_wall(visited)).any()
    # The terminal-only goal reward slows the robot near the goal (it aims to arrive at the horizon's end).
    assert np.linalg.norm(visited - np.asarray(GOAL_WORLD), axis=-1).min() < 0.7
