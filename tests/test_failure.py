"""Failure labels on constructed grids: base contact with ground and walls, falls, stalls."""

import math

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from fdm_jax.sim import failure
from fdm_jax.robots.sensors import base_kinematics
from fdm_jax.terrain.grid import World

RES = 0.05
HALF = jnp.array([0.4, 0.15, 0.1])
CFG = failure.FailureConfig()


def _grid(heights_fn, half=5.0):
    n = int(round(2 * half / RES)) + 1
    coords = -half + RES * np.arange(n)
    xx, yy = np.meshgrid(coords, coords)
    return World.from_heights(heights_fn(xx, yy).astype(np.float32), RES).grid()


FLAT = _grid(lambda x, y: 0 * x)
WALL_X = 1.0  # a 1 m wall for x >= 1
WALL = _grid(lambda x, y: np.where(x >= WALL_X - 1e-6, 1.0, 0.0))


def _rot_y(angle):
    c, s = math.cos(angle), math.sin(angle)
    return jnp.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def _rot_z(angle):
    c, s = math.cos(angle), math.sin(angle)
    return jnp.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


@pytest.fixture(scope="module")
def touches():
    fn = jax.jit(failure.base_penetration, static_argnames=("margin", "samples"))
    return lambda grid, pos, rot=jnp.eye(3): bool(fn(grid, jnp.asarray(pos), rot, HALF, jnp.zeros(3),
                                                       margin=CFG.contact_margin))


def test_base_on_flat_ground(touches):
    assert not touches(FLAT, [0.0, 0.0, 0.5])
    assert not touches(FLAT, [0.0, 0.0, 0.1 + 1.5 * CFG.contact_margin])
    assert touches(FLAT, [0.0, 0.0, 0.1 + 0.5 * CFG.contact_margin])  # resting within the margin
    assert touches(FLAT, [0.0, 0.0, 0.09])  # sunk in


def test_base_front_into_a_wall(touches):
    # The bilinear wall face reaches the box bottom (0.4 m up) at x = 0.95 + 0.05 * 0.4: the box's front
    # (x + 0.4) counts from there on, a centimetre of margin moving it by less than a millimetre.
    face = WALL_X - RES + RES * 0.4
    assert not touches(WALL, [face - 0.4 - 0.003, 0.0, 0.5])
    assert touches(WALL, [face - 0.4 + 0.003, 0.0, 0.5])
    # Turned to face +y, the same wall is beside the robot: only its side (0.15 m) may reach.
    assert not touches(WALL, [face - 0.15 - 0.003, 0.0, 0.5], _rot_z(math.pi / 2))
    assert touches(WALL, [face - 0.15 + 0.003, 0.0, 0.5], _rot_z(math.pi / 2))


def test_base_pitched_nose_down(touches):
    pitch = math.radians(30)  # about +y: the front goes down
    corner_drop = 0.4 * math.sin(pitch) + 0.1 * math.cos(pitch)
    assert touches(FLAT, [0.0, 0.0, corner_drop - 0.02], _rot_y(pitch))
    assert not touches(FLAT, [0.0, 0.0, corner_drop + 0.02], _rot_y(pitch))


def test_tilt():
    assert not failure.tilted(_rot_y(math.radians(59)))
    assert failure.tilted(_rot_y(math.radians(61)))
    assert failure.tilted(_rot_y(math.pi))


def test_obstacle_ahead():
    step_at = lambda d: _grid(lambda x, y: np.where(x >= d, 0.2, 0.0))
    pos = jnp.array([0.0, 0.0, 0.5])
    assert failure.obstacle_ahead(step_at(0.5), pos, 0.0)
    assert not failure.obstacle_ahead(step_at(1.0), pos, 0.0)
    assert not failure.obstacle_ahead(step_at(0.5), pos, math.pi)  # behind the robot
    assert not failure.obstacle_ahead(_grid(lambda x, y: np.where(x >= 0.5, 0.05, 0.0)), pos, 0.0)  # a curb


def test_stall_needs_a_full_second_of_pushing():
    cfg, dt = failure.StallConfig(), 0.02
    command, still = jnp.array([0.5, 0.0, 0.0]), jnp.zeros(3)
    t = jnp.zeros(())
    for _ in range(49):
        t, stalled = failure.update_stall(t, command, still, jnp.array(True), dt, cfg)
    assert not stalled
    for _ in range(2):
        t, stalled = failure.update_stall(t, command, still, jnp.array(True), dt, cfg)
    assert stalled
    moving = jnp.array([0.3, 0.0, 0.0])
    for args in [(command, moving, True), (jnp.array([0.1, 0.0, 0.0]), still, True), (command, still, False)]:
        t_next, stalled = failure.update_stall(t, args[0], args[1], jnp.array(args[2]), dt, cfg)
        assert float(t_next) == 0.0 and not stalled


def _base(pos, yaw=0.0):
    qpos = jnp.array([*pos, math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)])
    return base_kinematics(qpos, jnp.zeros(6))


@pytest.fixture(scope="module")
def step():
    return jax.jit(failure.failure_step, static_argnames=("dt", "cfg"))


def test_failure_step_is_sticky_and_names_causes(step):
    colliders = failure.BoxColliders(HALF[None], jnp.zeros((1, 3)))
    state = failure.FailureState.initial()
    state, flags = step(state, WALL, _base([0.0, 0.0, 0.5]), jnp.zeros(3), colliders, dt=0.02, cfg=CFG)
    assert not state.failed and not flags.any
    state, flags = step(state, WALL, _base([0.7, 0.0, 0.5]), jnp.zeros(3), colliders, dt=0.02, cfg=CFG)
    assert state.failed and flags.contact and not flags.fall and not flags.stall
    state, flags = step(state, WALL, _base([0.0, 0.0, 0.5]), jnp.zeros(3), colliders, dt=0.02, cfg=CFG)
    assert state.failed and not flags.any


def test_failure_step_checks_every_box(step):
    # A hip box sticking out 0.3 m ahead of a small base: the base is clear of the wall, the hips are not.
    hips = failure.BoxColliders(jnp.array([[0.2, 0.15, 0.1], [0.05, 0.2, 0.05]]),
                                jnp.array([[0.0, 0.0, 0.0], [0.3, 0.0, 0.0]]))
    base_only = failure.BoxColliders(hips.half_size[:1], hips.offset_base[:1])
    pose = _base([0.65, 0.0, 0.5])
    for colliders, expect in [(base_only, False), (hips, True)]:
        _, flags = step(failure.FailureState.initial(), WALL, pose, jnp.zeros(3), colliders, dt=0.02, cfg=CFG)
        assert bool(flags.contact) == expect


def test_failure_step_counts_stalls_only_where_enabled(step):
    # Stopped 0.4 m before the wall, clear of it, pushing forward for 1.2 s.
    colliders = failure.BoxColliders(jnp.array([[0.2, 0.15, 0.1]]), jnp.zeros((1, 3)))
    command, base = jnp.array([0.8, 0.0, 0.0]), _base([WALL_X - 0.4, 0.0, 0.5])
    for cfg, expect in [(CFG, False), (failure.FailureConfig(stall_enabled=True), True)]:
        state = failure.FailureState.initial()
        for _ in range(60):
            state, flags = step(state, WALL, base, command, colliders, dt=0.02, cfg=cfg)
        assert not flags.contact
        assert bool(flags.stall) == expect and bool(state.failed) == expect


MJCF = """
<mujoco>
  <worldbody>
    <body name="base" pos="0 0 0.5">
      <freejoint/>
      <geom type="box" size="0.4 0.15 0.1" pos="0.05 0 0"/>
      <geom type="box" size="0.1 0.1 0.1" pos="0 0 0.3" contype="0" conaffinity="0"/>
      <geom type="sphere" size="0.05" pos="0.3 0 -0.3"/>
    </body>
  </worldbody>
</mujoco>
"""


def test_colliders_from_model():
    model = mujoco.MjModel.from_xml_string(MJCF)
    boxes = failure.BoxColliders.from_model(model, "base")
    np.testing.assert_allclose(boxes.half_size, [[0.4, 0.15, 0.1]])
    np.testing.assert_allclose(boxes.offset_base, [[0.05, 0.0, 0.0]])
    with pytest.raises(ValueError, match="no body named"):
        failure.BoxColliders.from_model(model, "trunk")
