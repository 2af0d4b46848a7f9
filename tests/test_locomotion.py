"""Platforms and their controllers: MJCF against specs, command tracking, random-command robustness,
stairs/ramp/step traversal (perceptive vs blind quadruped) and the wheeled robot's missing sideways motion.

Everything runs through the project's own rollout path: `Simulator` on the MuJoCo C backend (the
platforms' pure JAX controller between ticks), the env's failure labels (base contact, tilt), and for
random commands the collection's own sampler and world builder.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from fdm_jax.data.commands import random_command_rollout
from fdm_jax.eval.locomotion import crossings, episode_ends_failed, ramp_course, stairs_course, step_course
from fdm_jax.robots import PLATFORM_NAMES, get_platform
from fdm_jax.robots.kinematics import legs_forward
from fdm_jax.sim.rollout import Simulator
from fdm_jax.sim.scene import build_model
from fdm_jax.terrain import build_world
from fdm_jax.terrain.grid import World

TICK = 0.02


# ---------------------------------------------------------------- worlds


def plane_world() -> World:
    """100 m x 100 m of flat ground: a minute of commands (about 30 m) stays well on it."""
    return World.from_heights(np.zeros((201, 201)), 0.5, origin=(-50.0, -50.0))


# ---------------------------------------------------------------- simulation


def simulate(name: str, world: World, starts, commands, seconds: float) -> dict[str, np.ndarray]:
    """Closed-loop rollouts of platform ``name`` from ``starts`` [(x, y, yaw)] under ``commands(tick) ->
    [envs, 3]``: the records of `Simulator.run` ([envs, T+1, ...]; failed envs freeze)."""
    sim = Simulator(name, world, backend="mujoco")
    starts = np.asarray(starts, np.float64)
    qpos, qvel = sim.standing(starts[:, :2], starts[:, 2])
    return sim.run(qpos, qvel, lambda k: np.asarray(commands(k), np.float32), int(round(seconds / TICK)))


def achieved_velocity(records: dict[str, np.ndarray]) -> np.ndarray:
    """[envs, T+1, 3] (vx, vy, yaw rate) in the base frame, as the command is given."""
    return records["base_vel"][..., [0, 1, 5]]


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
    platform = get_platform("quadruped_scripted")
    model = mujoco.MjModel.from_xml_path(str(platform.mjcf_path))
    assert 45.0 < model.body_mass.sum() < 55.0
    hips_x = np.abs(np.array(platform.robot.geometry.hip_pos_base)[:, 0]).max()
    assert platform.base_box_half[0] - hips_x >= 0.09, "the base must reach past the hips"


def test_joint_torque_matches_the_actuators():
    """joint_torque (the energy label) equals MuJoCo's actuator force, saturation included."""
    rng = np.random.default_rng(0)
    for name in ("quadruped_scripted", "wheeled"):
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
    platform = get_platform("quadruped_scripted")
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
    sphere, capsule = int(mujoco.mjtGeom.mjGEOM_SPHERE), int(mujoco.mjtGeom.mjGEOM_CAPSULE)
    assert {model.geom_type[g] for g in colliders} <= {sphere, capsule}

    def lowest_point(g):  # of a sphere, or of a capsule along its axis (the geom frame's z)
        half_length = model.geom_size[g][1] if model.geom_type[g] == capsule else 0.0
        return data.geom_xpos[g][2] - half_length * abs(data.geom_xmat[g][8]) - model.geom_size[g][0]

    lowest = np.sort([lowest_point(g) for g in colliders])
    np.testing.assert_allclose(lowest[:4], 0.0, atol=2e-3)  # four feet or wheels on the ground
    assert np.all(lowest[4:] > 2e-3)  # shanks and thighs clear of it
    assert data.qpos[2] == pytest.approx(platform.nominal_height)


# ---------------------------------------------------------------- locomotion


def test_quadruped_tracks_commands_on_plane():
    commands = np.array([[0.8, 0.0, 0.0], [0.0, 0.3, 0.0], [0.0, 0.0, 0.8]])
    records = simulate("quadruped_scripted", plane_world(), [(0.0, 0.0, 0.0)] * 3, lambda k: commands, 10.0)
    settled = records["pos_world"].shape[1] // 2
    achieved = achieved_velocity(records)[:, settled:].mean(axis=1)
    assert not records["failed"].any()
    for i, axis in enumerate((0, 1, 2)):
        assert achieved[i, axis] == pytest.approx(commands[i, axis], rel=0.10), (i, achieved[i])


def test_commands_beyond_the_gait_are_tracked_at_the_closest_feasible_one():
    """Turning at full speed exceeds the trot's envelope: it turns on the same curvature, slower."""
    gait = get_platform("quadruped_scripted").robot.gait
    from fdm_jax.robots.trot import feasible_command

    inside = jnp.array([0.8, 0.0, 0.3])
    np.testing.assert_allclose(feasible_command(gait, inside), inside)
    fast_turn = np.asarray(feasible_command(gait, jnp.array([1.5, 0.0, 1.0])))
    assert fast_turn[0] * fast_turn[2] == pytest.approx(gait.max_turn_accel, rel=1e-5)
    assert fast_turn[0] / fast_turn[2] == pytest.approx(1.5, rel=1e-5)
    records = simulate("quadruped_scripted", plane_world(), [(0.0, 0.0, 0.0)], lambda k: [[1.5, 0.0, 1.0]], 10.0)
    achieved = achieved_velocity(records)[0, 250:].mean(axis=0)
    assert not records["failed"].any()
    np.testing.assert_allclose(achieved[[0, 2]], fast_turn[[0, 2]], rtol=0.15)


def test_quadruped_stands_up_to_a_minute_of_training_commands():
    """The demo's plane test set, collected the way collection does it: 64 robots x 60 s of the training
    command sampler (linear and normal segments, the full ranges), respawning after a failure (0 falls at
    seeds 1000, 1001 and 1002 at this commit; 12 and 19 without the gait's envelope)."""
    seed = 1000
    world = build_world("plane", seed)
    records = random_command_rollout("quadruped_scripted", world, "mujoco", jax.random.key(seed), 64, 60.0)
    assert episode_ends_failed(records) <= 1


def test_perceptive_quadruped_climbs_stairs_at_three_seeds():
    """0.15 m stairs up and down, 10 tries at each of three seeds (19 of 30 at this commit: 6, 8, 5, with
    colliding shanks; the seeds `TrotConfig.shank_reach` was chosen on)."""
    world, far_end = stairs_course()
    assert sum(crossings("quadruped_scripted", world, far_end, seed=seed) for seed in range(3)) >= 16


@pytest.mark.parametrize("obstacle", ["stairs", "ramp"])
def test_perceptive_quadruped_climbs_where_blind_one_fails(obstacle):
    world, far_end = {"stairs": stairs_course, "ramp": ramp_course}[obstacle]()
    assert crossings("quadruped_scripted", world, far_end) >= 5
    assert crossings("quadruped_quiet", world, far_end) <= 2


def test_both_quadrupeds_fail_on_a_step_beyond_reach():
    world, far_end = step_course(0.4)
    for name in ("quadruped_scripted", "quadruped_quiet"):
        assert crossings(name, world, far_end, tries=5) == 0


def test_wheeled_does_not_move_sideways():
    commands = np.array([[0.0, 0.4, 0.0], [0.6, 0.0, 0.0]])
    records = simulate("wheeled", plane_world(), [(0.0, 0.0, 0.0)] * 2, lambda k: commands, 5.0)
    moved = records["pos_world"][:, -1, 0:2] - records["pos_world"][:, 0, 0:2]
    assert np.abs(moved[0]).max() < 0.05, "asked to move sideways, it must stay put"
    assert moved[1, 0] > 2.0 and abs(moved[1, 1]) < 0.1, "asked to drive forward, it must"


def test_the_locomotion_page_is_its_json_for_a_small_evaluation():
    import copy
    import json

    from fdm_jax.eval.locomotion import LocomotionEvalConfig, evaluate_platform, render_page

    cfg = LocomotionEvalConfig(seeds=(5,), flat_envs=4, flat_seconds=12.0, rises=(0.15,), stair_tries=2,
                               failing_worlds=("3d",), test_envs=4, test_seconds=12.0, floor_envs=4, nav_tiles=1)
    figures = evaluate_platform("quadruped_scripted", cfg)
    assert figures["falls"] >= 0 and figures["flat_ground"]["5"]["windows"] > 0
    assert 0.0 < figures["const_vel_final_error_m"] < 3.0 and figures["flat_ground"]["5"]["energy_per_tick"] > 0
    assert 0 <= figures["stairs"]["0.15"]["5"] <= 2
    failing = figures["failing_windows"]["3d"]["5"]
    assert len(failing["windows"]) == 4 and sum(failing["windows"]) > 0
    assert all(0 <= f <= w for f, w in zip(failing["failing"], failing["windows"]))
    floor = figures["floor_3d"]["5"]
    assert sum(floor["windows"]) > 0 and all(d >= 0 for d in floor["distance_m"])
    # A second platform on the same seeds gets its paired difference from the first: here the same figures
    # with one more failing window in each env slot that has room for it (evaluating a second robot would
    # double the test's minutes and test nothing the first does not).
    quiet = copy.deepcopy(figures)
    counts = quiet["failing_windows"]["3d"]["5"]
    counts["failing"] = [min(f + 1, w) for f, w in zip(counts["failing"], counts["windows"])]
    # A third, learned on another scripted gait (here one that never fails), is paired with that gait.
    steady = copy.deepcopy(figures)
    steady["failing_windows"]["3d"]["5"]["failing"] = [0] * len(counts["failing"])
    results = json.loads(json.dumps({"config": cfg.__dict__, "platforms": {
        "quadruped_scripted": figures, "quadruped_zquiet": quiet, "quadruped_zsteady": steady,
        "quadruped_zsteady_learned": quiet}}))
    results["policies"] = {
        "quadruped_zquiet": {"total_steps": 1_000, "commit": "abc1234", "path": "runs/a",
                             "baseline": "quadruped_scripted"},
        "quadruped_zsteady_learned": {"total_steps": 2_000, "commit": "abc1234", "path": "runs/b",
                                      "baseline": "quadruped_zsteady"}}
    page = render_page(results)
    # One --policy flag with every run: tyro would keep only the last of two flags.
    assert "--policy runs/a runs/b`" in page
    assert "residual over `quadruped_scripted`, 1,000 env steps, trained at commit abc1234 (`runs/a`)" in page
    assert f"{figures['const_vel_final_error_m']:.2f}" in page and "5 of 6" in page
    highest = "0.15" if figures["stairs"]["0.15"]["5"] == 2 else "none"  # 90 % of 2 tries: both
    assert f"at every seed (m) | {highest} | {highest} |" in page
    share = sum(failing["failing"]) / sum(failing["windows"])
    quiet_share = sum(quiet["failing_windows"]["3d"]["5"]["failing"]) / sum(quiet["failing_windows"]["3d"]["5"]["windows"])
    # Columns: the gaits (the trot first), then the policies, each against its own gait.
    assert (f"{share:.2f} | 0.00 | {quiet_share:.2f} ({quiet_share - share:+.2f} " in page
            and f" | {quiet_share:.2f} ({quiet_share:+.2f} " in page)
    oracle = figures["oracle_nav3d"]["5"]
    assert oracle["kind"][0] in ("stairs", "ramp") and oracle["success"][0] + oracle["failed"][0] + \
        oracle["timed_out"][0] == 1  # each tile ends one way
    assert "{} / {} / {}".format(oracle["success"][0], oracle["failed"][0], oracle["timed_out"][0]) in page
