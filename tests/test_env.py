"""The env on both backends: shapes, no NaNs, failure labels and freezing, backend equivalence."""

import numpy as np
import pytest

from fdm_jax.robots import get_platform
from fdm_jax.sim.rollout import Simulator
from fdm_jax.robots.sensors import proprio_dim
from fdm_jax.terrain.grid import World

RES = 0.05


def _flat(size_m=16.0):
    n = int(size_m / RES) + 1
    return np.zeros((n, n), np.float32)


def _wall_world(wall_x=1.5):
    """Flat ground with a 1.5 m high wall across the world at x >= wall_x (robots start at x = 0)."""
    heights = _flat()
    world = World.from_heights(heights, RES, name="wall")
    xs = world.origin[0] + RES * np.arange(heights.shape[1])
    heights[:, xs >= wall_x] = 1.5
    return World.from_heights(heights, RES, name="wall")


@pytest.fixture(scope="module")
def wall_sim():
    return Simulator("quadruped_scripted", _wall_world(), backend="mujoco")


@pytest.fixture(scope="module")
def wall_run(wall_sim):
    """Three robots at x = 0 walking at 0.8 m/s towards the wall at x = 1.5, for 4 s."""
    xy = np.array([[0.0, -2.0], [0.0, 0.0], [0.0, 2.0]])
    qpos, qvel = wall_sim.standing(xy, np.zeros(3))
    command = np.tile([[0.8, 0.0, 0.0]], (3, 1)).astype(np.float32)
    return wall_sim.run(qpos, qvel, lambda t: command, 200)


def test_records_have_documented_shapes_and_no_nans(wall_run):
    n, t = 3, 201
    p = proprio_dim(get_platform("quadruped_scripted").n_joints)
    expected = {"pos_world": (n, t, 3), "yaw": (n, t), "proprio": (n, t, p), "command": (n, t, 3),
                "collision": (n, t), "failed": (n, t), "valid": (n, t), "unstable": (n, t), "energy": (n, t), "base_vel": (n, t, 6),
                "episode": (n, t)}
    assert {k: v.shape for k, v in wall_run.items()} == expected
    for name, values in wall_run.items():
        assert np.all(np.isfinite(values)), name


def test_walking_into_a_wall_fails_within_one_second_of_contact(wall_run):
    failed = wall_run["failed"]
    assert failed[:, -1].all(), "every robot walked into the wall"
    first_fail = failed.argmax(axis=1)
    # Contact is first possible when the base box front (0.3 m ahead of the base origin) reaches the wall's
    # foot: the hfield (and the grid) rise linearly over the last cell before x = 1.5.
    front_x = wall_run["pos_world"][:, :, 0] + get_platform("quadruped_scripted").base_box_half[0]
    reached = front_x >= 1.5 - RES - 0.02
    assert reached.any(axis=1).all()
    first_touch = reached.argmax(axis=1)
    assert np.all(first_fail >= first_touch) and np.all(first_fail - first_touch <= 50), (first_touch, first_fail)


def test_labels_and_state_stay_frozen_after_failure(wall_run):
    first_fail = wall_run["failed"].argmax(axis=1)
    observed = {k: v for k, v in wall_run.items() if k != "command"}  # commands are inputs, not frozen
    for env, t in enumerate(first_fail):
        for name, values in observed.items():
            np.testing.assert_array_equal(values[env, t:], np.broadcast_to(values[env, t], values[env, t:].shape),
                                          err_msg=name)


@pytest.mark.parametrize("backend", ["mujoco", "mjx"])
def test_failed_envs_respawn_at_their_pool_pose_in_a_new_episode(backend):
    """Robots 0.3 m from a wall walk into it; each restarts standing at its next pool pose, 3 m back."""
    sim = Simulator("quadruped_scripted", _wall_world(), backend=backend)
    qpos, qvel = sim.standing(np.array([[1.0, -1.0], [1.0, 1.0]]), np.zeros(2))
    pool_xy = np.array([[[-2.0, -1.0], [-2.0, -1.5]], [[-2.0, 1.0], [-2.0, 1.5]]])
    pool, _ = sim.standing(pool_xy.reshape(-1, 2), np.zeros(4))
    command = np.tile([[0.8, 0.0, 0.0]], (2, 1)).astype(np.float32)
    rec = sim.run(qpos, qvel, lambda t: command, 150, respawn=pool.reshape(2, 2, -1))
    for env in range(2):
        episode, failed = rec["episode"][env], rec["failed"][env]
        fail_tick = int(failed.argmax())
        assert failed[fail_tick] and episode[fail_tick] == 0, "walked into the wall in the first episode"
        assert np.all(episode[fail_tick + 1:] == 1) and not failed[fail_tick + 1:].any()
        # The new episode starts where the pool says and walks on from there (it is not frozen).
        np.testing.assert_allclose(rec["pos_world"][env, fail_tick + 1, :2], pool_xy[env, 0], atol=0.05)
        assert rec["pos_world"][env, -1, 0] > rec["pos_world"][env, fail_tick + 1, 0] + 0.02
        assert rec["valid"][env].all()


def test_mujoco_backend_steps_only_live_envs(wall_sim):
    """Frozen envs are skipped, not stepped and discarded; the live ones step exactly as in a full batch."""
    backend = wall_sim.backend
    qpos, qvel = wall_sim.standing(np.array([[0.0, -2.0], [0.0, 0.0], [0.0, 2.0]]), np.zeros(3))
    qvel[:, 0] = 0.5  # moving, so a skipped step would show
    state = backend.init(qpos, qvel)
    ctrl = np.tile(qpos[:1, 7:], (3, 1))
    full = backend.advance(state, ctrl)
    masked = backend.advance(state, ctrl, active=np.array([True, False, True]))
    np.testing.assert_array_equal(masked[[0, 2]], full[[0, 2]])
    np.testing.assert_array_equal(masked[1], state[1])
    assert not np.array_equal(full[1], state[1])


def test_leaving_the_world_ends_an_env_without_failure():
    heights = np.zeros((int(6 / RES) + 1, int(6 / RES) + 1), np.float32)
    sim = Simulator("quadruped_scripted", World.from_heights(heights, RES), backend="mujoco")
    qpos, qvel = sim.standing(np.array([[0.0, 0.0]]), np.zeros(1))
    rec = sim.run(qpos, qvel, lambda t: np.array([[1.0, 0.0, 0.0]], np.float32), 150)
    assert not rec["valid"][0, -1] and not rec["failed"][0].any()


AGREE_XY = np.array([[0.0, 0.0], [1.0, 1.0]])
AGREE_COMMAND = np.array([[0.6, 0.2, 0.3], [0.4, -0.2, -0.5]], np.float32)


@pytest.fixture(scope="module")
def flat_sims():
    """Both backends on 8 m of flat ground (one MJX compile shared by the tests that use it)."""
    world = World.from_heights(_flat(8.0), RES)
    return {backend: Simulator("quadruped_scripted", world, backend=backend) for backend in ("mujoco", "mjx")}


def test_mjx_and_mujoco_backends_agree_over_one_second(flat_sims):
    """Same model, controller and commands on both engines for 1 s (50 ticks).

    MJX runs float32 and MuJoCo C float64, and contact solving is iterative, so trajectories drift apart
    slowly; on flat ground over 1 s a few centimetres is the expected size of that drift (prototype: about
    1 cm), while a frame, sign or timing bug would show up as decimetres or radians.
    """
    yaw = np.array([0.0, 0.7])
    runs = {}
    for backend, sim in flat_sims.items():
        qpos, qvel = sim.standing(AGREE_XY, yaw)
        runs[backend] = sim.run(qpos, qvel, lambda t: AGREE_COMMAND, 50)
    c, j = runs["mujoco"], runs["mjx"]
    assert np.abs(c["pos_world"] - j["pos_world"]).max() < 0.03
    dyaw = np.angle(np.exp(1j * (c["yaw"] - j["yaw"])))
    assert np.abs(dyaw).max() < 0.05
    # Both walked (from standing, under the gait's acceleration limit, 1 s covers about 0.1-0.2 m):
    # agreement is not just two robots standing still.
    assert np.linalg.norm(c["pos_world"][:, -1, :2] - c["pos_world"][:, 0, :2], axis=-1).min() > 0.08
    assert not c["unstable"].any() and not j["unstable"].any()


@pytest.mark.parametrize("backend", ["mujoco", "mjx"])
def test_a_physics_blow_up_ends_the_env_and_is_labelled(flat_sims, backend):
    """A NaN velocity: MJX carries the NaN on, MuJoCo C resets the diverged env to the model's default pose
    (a jump); either way the env ends there, unstable, while its neighbour walks on."""
    sim = flat_sims[backend]
    qpos, qvel = sim.standing(AGREE_XY, np.zeros(2))
    qvel[1, 0] = np.nan
    rec = sim.run(qpos, qvel, lambda t: AGREE_COMMAND, 50)
    assert rec["unstable"][1, 1] and not rec["valid"][1, -1] and not rec["failed"][1].any()
    assert not rec["unstable"][0].any() and rec["valid"][0].all()


def test_a_blow_up_over_terrain_is_not_labelled_a_failure():
    """MuJoCo C's reset pose sits at the world's centre, here inside a 1.5 m block: the tick of the jump
    would touch it, but a diverged env ends unstable, not failed (its windows are dropped, not labelled)."""
    heights = _flat()
    world = World.from_heights(heights, RES)
    xs = world.origin[0] + RES * np.arange(heights.shape[1])
    heights[:, np.abs(xs) < 0.5] = 1.5
    sim = Simulator("quadruped_scripted", World.from_heights(heights, RES), backend="mujoco")
    qpos, qvel = sim.standing(np.array([[-2.0, 0.0]]), np.zeros(1))
    qvel[0, 0] = 1e12  # finite at t0, diverges in the first step
    rec = sim.run(qpos, qvel, lambda t: AGREE_COMMAND[:1], 10)
    assert abs(rec["pos_world"][0, 1, 0]) < 0.5, "the reset pose is over the block"
    assert rec["unstable"][0, 1] and not rec["valid"][0, 1] and not rec["failed"][0].any()


def test_wheeled_pressed_against_a_wall_fails_by_stalling():
    """Its wheels reach past its base box, so it can push against a wall without base contact: the
    stall label (commanded forward, no progress for 1 s, obstacle ahead) must catch it."""
    sim = Simulator("wheeled", _wall_world(), backend="mujoco")
    assert sim.cfg.failure.stall_enabled
    qpos, qvel = sim.standing(np.array([[0.0, 0.0]]), np.zeros(1))
    rec = sim.run(qpos, qvel, lambda t: np.array([[0.8, 0.0, 0.0]], np.float32), 300)
    speed = np.linalg.norm(np.diff(rec["pos_world"][0, :, :2], axis=0), axis=-1) / 0.02
    assert rec["failed"][0, -1]
    first_fail = rec["failed"][0].argmax()
    started = (speed > 0.3).argmax()
    stopped = started + (speed[started:] < 0.05).argmax()
    # It drove up to the wall (its wheels' front, 0.32 m ahead of the base, at the wall) and was labelled
    # within 1.5 s of coming to a stop there.
    assert rec["pos_world"][0, first_fail, 0] > 1.5 - 0.4
    assert 0 <= first_fail - stopped <= 75, (started, stopped, first_fail)
