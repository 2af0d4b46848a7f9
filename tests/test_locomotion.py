"""Platforms and their controllers: MJCF against specs, command tracking, random-command robustness,
stairs/ramp/step traversal (perceptive vs blind quadruped) and the wheeled robot's missing sideways motion.

Physics runs on MuJoCo C (mj_step, four 200 Hz steps per 50 Hz tick); the controller is the platforms'
pure JAX function, jitted and vmapped over envs once per platform.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from fdm_jax.robots import PLATFORM_NAMES, get_platform
from fdm_jax.robots.kinematics import legs_forward
from fdm_jax.sim.scene import build_model
from fdm_jax.terrain.grid import World

TICK_STEPS = 4
TICK = 0.02
FALL_TILT_DEG = 60.0
# Test worlds: 13 m x 4 m at 2.5 cm (stair edges stay sharp), obstacles across the whole width.
RES = 0.025
X0, NX, NY = -3.0, 521, 161
COMMAND_LOW = np.array([-0.1, -0.4, -1.0])
COMMAND_HIGH = np.array([1.5, 0.4, 1.0])


# ---------------------------------------------------------------- worlds


def _world(profile: np.ndarray) -> World:
    return World.from_heights(np.tile(profile, (NY, 1)), RES, origin=(X0, -(NY - 1) * RES / 2))


def _x() -> np.ndarray:
    return X0 + RES * np.arange(NX)


def plane_world() -> World:
    """100 m x 100 m of flat ground: a minute of random commands (about 30 m) stays well on it."""
    return World.from_heights(np.zeros((201, 201)), 0.5, origin=(-50.0, -50.0))


def stairs_world(rise=0.15, tread=0.3, steps=5, start=1.0, landing=1.2) -> tuple[World, float]:
    """A flight of ``steps`` risers up, a landing, the same flight down; returns (world, far end x)."""
    x, h = _x(), np.zeros(NX)
    down = start + steps * tread + landing
    for i in range(steps):
        h[x >= start + i * tread] = rise * (i + 1)
    for i in range(steps):
        h[x >= down + i * tread] = rise * (steps - 1 - i)
    return _world(h), down + steps * tread


def ramp_world(degrees=20.0, start=1.0, length=1.5, landing=1.2) -> tuple[World, float]:
    x, slope = _x(), np.tan(np.radians(degrees))
    top = slope * length
    down = start + length + landing
    h = np.minimum(np.clip((x - start) * slope, 0, top), np.clip(top - (x - down) * slope, 0, top))
    return _world(h), down + length


def step_world(height=0.4, start=1.0, length=1.5) -> tuple[World, float]:
    x = _x()
    return _world(np.where((x >= start) & (x < start + length), height, 0.0)), start + length


# ---------------------------------------------------------------- simulation


@functools.lru_cache(maxsize=None)
def _controller(name: str):
    platform = get_platform(name)
    init = jax.jit(jax.vmap(platform.controller_init))
    step = jax.jit(jax.vmap(platform.controller_step, in_axes=(0, 0, 0, 0, None)))
    return platform, init, step


def simulate(name: str, world: World, starts, commands, seconds: float):
    """Closed-loop rollouts of platform ``name`` from ``starts`` [(x, y, yaw)], ``commands(tick) -> [envs, 3]``.

    Returns (qpos [ticks, envs, nq], qvel [ticks, envs, nv], base_contact [ticks, envs] bool).
    """
    platform, init, step = _controller(name)
    model = build_model(platform.mjcf_path, world)
    grid = world.grid()
    base_geom = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "base")
    datas = [mujoco.MjData(model) for _ in starts]
    for data, (x, y, yaw) in zip(datas, starts):
        xy = jnp.array([x, y])
        data.qpos[:] = np.asarray(platform.initial_qpos(xy, yaw, jnp.asarray(0.0)))
        mujoco.mj_forward(model, data)
    ticks = int(round(seconds / TICK))
    qpos = np.zeros((ticks, len(datas), model.nq))
    qvel = np.zeros((ticks, len(datas), model.nv))
    contact = np.zeros((ticks, len(datas)), bool)
    state = init(jnp.asarray(np.stack([d.qpos for d in datas]), jnp.float32))
    for k in range(ticks):
        now_q = jnp.asarray(np.stack([d.qpos for d in datas]), jnp.float32)
        now_v = jnp.asarray(np.stack([d.qvel for d in datas]), jnp.float32)
        state, ctrl = step(state, now_q, now_v, jnp.asarray(commands(k), jnp.float32), grid)
        ctrl = np.asarray(ctrl)
        for i, data in enumerate(datas):
            data.ctrl[:] = ctrl[i]
            for _ in range(TICK_STEPS):
                mujoco.mj_step(model, data)
                hits = data.contact.geom[: data.ncon]
                contact[k, i] |= bool((hits == base_geom).any())
            qpos[k, i], qvel[k, i] = data.qpos, data.qvel
    return qpos, qvel, contact


def tilt_deg(quat: np.ndarray) -> np.ndarray:
    """Angle between base z and world z, [...] degrees, from quaternions [..., 4] (w, x, y, z)."""
    x, y = quat[..., 1], quat[..., 2]
    return np.degrees(np.arccos(np.clip(1 - 2 * (x * x + y * y), -1.0, 1.0)))


def heading_velocity(qpos: np.ndarray, qvel: np.ndarray) -> np.ndarray:
    """[..., 3] (vx, vy heading frame, yaw rate) from qpos [..., nq], qvel [..., nv]."""
    w, x, y, z = (qpos[..., i] for i in range(3, 7))
    yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    c, s = np.cos(yaw), np.sin(yaw)
    vx = c * qvel[..., 0] + s * qvel[..., 1]
    vy = -s * qvel[..., 0] + c * qvel[..., 1]
    # yaw rate: world z of the base-frame angular velocity
    rz = np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], axis=-1)
    return np.stack([vx, vy, (rz * qvel[..., 3:6]).sum(-1)], axis=-1)


def random_commands(rng: np.random.Generator, envs: int, seconds: float, hold: float = 0.5) -> np.ndarray:
    """[ticks, envs, 3] time-correlated commands, each held ``hold`` s: a <- beta a + (1 - beta) U(range)."""
    segments = int(seconds / hold)
    out = np.zeros((segments, envs, 3))
    a = rng.uniform(COMMAND_LOW, COMMAND_HIGH, (envs, 3))
    for s in range(segments):
        beta = rng.uniform(0.0, 1.0, (envs, 1))
        a = beta * a + (1 - beta) * rng.uniform(COMMAND_LOW, COMMAND_HIGH, (envs, 3))
        out[s] = a
    return np.repeat(out, int(round(hold / TICK)), axis=0)


def traverse(name: str, world: World, far_end: float, tries: int = 10, seed: int = 0, vx: float = 0.5):
    """Successes out of ``tries`` walks over the obstacle: past ``far_end`` with no fall and no base contact."""
    rng = np.random.default_rng(seed)
    starts = [(rng.uniform(-0.4, -0.2), rng.uniform(-0.2, 0.2), rng.uniform(-0.1, 0.1)) for _ in range(tries)]
    seconds = (far_end + 1.0) / vx + 5.0
    qpos, _, contact = simulate(name, world, starts, lambda k: np.tile([vx, 0.0, 0.0], (tries, 1)), seconds)
    fell = (tilt_deg(qpos[..., 3:7]) > FALL_TILT_DEG).any(axis=0)
    passed = qpos[-1, :, 0] > far_end + 0.3
    return int((passed & ~fell & ~contact.any(axis=0)).sum())


# ---------------------------------------------------------------- specs


def test_unknown_platform_names_the_choices():
    with pytest.raises(ValueError, match="wheeled"):
        get_platform("hexapod")


@pytest.mark.parametrize("name", PLATFORM_NAMES)
def test_mjcf_matches_platform_spec(name):
    platform = get_platform(name)
    model = mujoco.MjModel.from_xml_path(str(platform.mjcf_path))
    assert model.opt.timestep == pytest.approx(0.005)
    assert model.nq == 7 + platform.n_joints and model.nu == platform.n_joints
    assert mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, 1) == "base"
    base = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "base")
    np.testing.assert_allclose(model.geom_size[base], platform.base_box_half)
    np.testing.assert_allclose(model.geom_pos[base], platform.base_box_offset)
    colliders = model.geom_contype != 0
    supported = {int(t) for t in (mujoco.mjtGeom.mjGEOM_SPHERE, mujoco.mjtGeom.mjGEOM_CAPSULE,
                                  mujoco.mjtGeom.mjGEOM_BOX)}
    assert {int(t) for t in model.geom_type[colliders]} <= supported
    assert (model.geom_conaffinity == 0).all(), "robot geoms must not collide with each other"


def test_quadruped_is_anymal_like():
    platform = get_platform("quadruped")
    model = mujoco.MjModel.from_xml_path(str(platform.mjcf_path))
    assert 45.0 < model.body_mass.sum() < 55.0
    hips_x = np.abs(np.array(platform.robot.geometry.hip_pos_base)[:, 0]).max()
    assert platform.base_box_half[0] - hips_x >= 0.09, "the base must reach past the hips"


def test_joint_torque_matches_the_actuators():
    """joint_torque (the energy label) equals MuJoCo's actuator force, saturation included."""
    rng = np.random.default_rng(0)
    for name in ("quadruped", "wheeled"):
        platform = get_platform(name)
        model = mujoco.MjModel.from_xml_path(str(platform.mjcf_path))
        data = mujoco.MjData(model)
        data.qpos[:] = np.asarray(platform.initial_qpos(jnp.zeros(2), 0.0, 0.0))
        data.qvel[6:] = rng.normal(0.0, 2.0, platform.n_joints)
        data.ctrl[:] = data.qpos[7:] * (name != "wheeled") + rng.normal(0.0, 0.5, platform.n_joints)
        data.ctrl[0] += 3.0  # beyond the torque limit
        mujoco.mj_forward(model, data)
        torque = platform.joint_torque(jnp.asarray(data.ctrl), jnp.asarray(data.qpos), jnp.asarray(data.qvel))
        np.testing.assert_allclose(np.asarray(torque), data.actuator_force, rtol=1e-4, atol=1e-3)


def test_leg_kinematics_match_mujoco():
    platform = get_platform("quadruped")
    model = mujoco.MjModel.from_xml_path(str(platform.mjcf_path))
    data = mujoco.MjData(model)
    rng = np.random.default_rng(1)
    geometry = platform.robot.geometry
    joints = rng.uniform(-0.5, 0.5, 12)
    joints[2::3] = rng.uniform(0.3, 2.0, 4) * np.array(geometry.knee_direction)
    data.qpos[:] = np.r_[0.0, 0.0, 1.0, 1.0, 0.0, 0.0, 0.0, joints]
    mujoco.mj_forward(model, data)
    feet = np.array([data.geom(f"{leg}_foot").xpos for leg in ("LF", "RF", "LH", "RH")]) - data.qpos[:3]
    np.testing.assert_allclose(np.asarray(legs_forward(geometry, jnp.asarray(joints))), feet, atol=1e-5)


@pytest.mark.parametrize("name", PLATFORM_NAMES)
def test_initial_pose_stands_on_the_ground(name):
    platform = get_platform(name)
    model = build_model(platform.mjcf_path, plane_world())
    data = mujoco.MjData(model)
    data.qpos[:] = np.asarray(platform.initial_qpos(jnp.array([0.5, -0.5]), 0.7, 0.0))
    mujoco.mj_forward(model, data)
    colliders = [g for g in range(model.ngeom) if model.geom_contype[g] and model.geom_bodyid[g] > 1]
    lowest = [data.geom_xpos[g][2] - model.geom_size[g][0] for g in colliders]
    np.testing.assert_allclose(lowest, 0.0, atol=2e-3)
    assert data.qpos[2] == pytest.approx(platform.nominal_height)


# ---------------------------------------------------------------- locomotion


def test_quadruped_tracks_commands_on_plane():
    commands = np.array([[0.8, 0.0, 0.0], [0.0, 0.3, 0.0], [0.0, 0.0, 0.8]])
    qpos, qvel, _ = simulate("quadruped", plane_world(), [(0.0, 0.0, 0.0)] * 3, lambda k: commands, 10.0)
    settled = slice(qpos.shape[0] // 2, None)
    achieved = heading_velocity(qpos[settled], qvel[settled]).mean(axis=0)
    for i, axis in enumerate((0, 1, 2)):
        assert achieved[i, axis] == pytest.approx(commands[i, axis], rel=0.10), (i, achieved[i])


def test_quadruped_survives_random_commands():
    envs, seconds = 16, 60.0
    commands = random_commands(np.random.default_rng(7), envs, seconds)
    qpos, _, _ = simulate("quadruped", plane_world(), [(0.0, 0.0, 0.0)] * envs, lambda k: commands[k], seconds)
    falls = (tilt_deg(qpos[..., 3:7]) > FALL_TILT_DEG).any(axis=0).sum()
    assert falls <= 1


@pytest.mark.parametrize("obstacle", ["stairs", "ramp"])
def test_perceptive_quadruped_climbs_where_blind_one_fails(obstacle):
    world, far_end = {"stairs": stairs_world, "ramp": ramp_world}[obstacle]()
    assert traverse("quadruped", world, far_end) >= 8
    assert traverse("quadruped_quiet", world, far_end) <= 2


def test_both_quadrupeds_fail_on_a_step_beyond_reach():
    world, far_end = step_world(0.4)
    for name in ("quadruped", "quadruped_quiet"):
        assert traverse(name, world, far_end, tries=5) == 0


def test_wheeled_does_not_move_sideways():
    commands = np.array([[0.0, 0.4, 0.0], [0.6, 0.0, 0.0]])
    qpos, _, _ = simulate("wheeled", plane_world(), [(0.0, 0.0, 0.0)] * 2, lambda k: commands, 5.0)
    moved = qpos[-1, :, 0:2] - qpos[0, :, 0:2]
    assert np.abs(moved[0]).max() < 0.05, "asked to move sideways, it must stay put"
    assert moved[1, 0] > 2.0 and abs(moved[1, 1]) < 0.1, "asked to drive forward, it must"
