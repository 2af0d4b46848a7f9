"""The policy-training env (brax `Env` over our worlds) on both physics paths, the brax shim, and PPO."""

import dataclasses
import functools
import json
import pathlib
import shutil

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from fdm_jax.locomotion import brax_compat
from fdm_jax.locomotion.env import (Curriculum, LocomotionConfig, LocomotionEnv, next_commanded_xy, next_level,
                                    spawn_roughness, wrap_for_training)
from fdm_jax.locomotion.train import PolicyTrainConfig, PPOConfig, platform_config, train_policy
from fdm_jax.robots.learned import next_reference_yaw
from fdm_jax.robots.policy import load_policy, load_training_params
from fdm_jax.sim.backends import HostTick, MujocoBackend
from fdm_jax.terrain.grid import height_at
from fdm_jax.terrain.worlds import WorldConfig

# One curriculum level: every spawn point at every restart.
PLANE = LocomotionConfig(world="plane", spawn_points=16, episode_s=0.2, curriculum=Curriculum(levels=1, initial_levels=1))


@functools.lru_cache(maxsize=None)
def _plane_env(backend: str) -> LocomotionEnv:
    """The PLANE env of `backend`, built once: the tests that roll it out share its compiled functions."""
    return LocomotionEnv(PLANE, backend=backend)


@functools.lru_cache(maxsize=None)
def _jitted(env):
    wrapped = wrap_for_training(env, episode_length=env.cfg.episode_ticks)
    return jax.jit(wrapped.reset), jax.jit(wrapped.step)


def _rollout(env, n_envs, n_steps, action=0.0):
    reset, step = _jitted(env)
    state = reset(jax.random.split(jax.random.PRNGKey(0), n_envs))
    states = [state]
    for _ in range(n_steps):
        states.append(step(states[-1], jnp.full((n_envs, env.action_size), action)))
    return states


@pytest.mark.parametrize("backend", ["mujoco", "mjx"])
def test_env_jits_with_shapes_and_no_nan(backend):
    env = _plane_env(backend)
    states = _rollout(env, n_envs=2, n_steps=3)
    for state in states:
        assert state.obs.shape == (2, env.observation_size)
        assert bool(jnp.all(jnp.isfinite(state.obs))) and bool(jnp.all(jnp.isfinite(state.reward)))
    assert set(states[-1].metrics) >= {"tracking_lin_vel", "feet_air_time", "termination"}
    # Standing robots on a plane neither fail nor leave.
    assert float(states[-1].done.sum()) == 0.0


def test_an_ended_episode_restarts_at_a_fresh_spawn_with_its_counters_at_zero():
    env = _plane_env("mujoco")
    states = _rollout(env, n_envs=2, n_steps=2 * env.cfg.episode_ticks)
    ends = [k for k, s in enumerate(states) if bool(jnp.all(s.done == 1.0))]
    assert ends == [env.cfg.episode_ticks, 2 * env.cfg.episode_ticks]  # brax's step count restarted too
    for k in ends:
        restarted = states[k]
        assert bool(jnp.all(restarted.info["tick"] == 0))
        assert bool(jnp.all(restarted.info["action"] == 0)) and bool(jnp.all(restarted.info["controller"].phase == 0))
        qpos, qvel = env.physics.qpos_qvel(restarted.pipeline_state)
        spawn = jnp.linalg.norm(qpos[:, None, :2] - env.level_xy.reshape(-1, 2)[None], axis=-1).min(axis=1)
        assert bool(jnp.all(spawn < 1e-5)) and bool(jnp.all(qvel == 0.0))  # standing at a spawn point
    first, second = (env.physics.qpos_qvel(states[k].pipeline_state)[0][:, :2] for k in ends)
    assert not bool(jnp.allclose(first, second))  # not the first spawn again, as brax's AutoReset would
    for k, state in enumerate(states[1:], start=1):  # the curriculum's metrics count on an episode's last tick
        assert bool(jnp.all((state.metrics["walked_m"] > 0) == (k in ends)))
        assert bool(jnp.all(state.metrics["curriculum_level"] == 0))  # one level


def test_curriculum_levels_off_the_locomotion_world_rank_the_spawn_points_by_roughness():
    env = LocomotionEnv(LocomotionConfig(world="train", spawn_points=400,
                                         curriculum=Curriculum(levels=4, initial_levels=1)), backend="mujoco")
    assert env.level_xy.shape == (4, 100, 2)
    by_level = spawn_roughness(env.grid, np.asarray(env.level_xy).reshape(-1, 2),
                               env.cfg.curriculum.roughness_radius_m).reshape(4, 100)
    assert (by_level[:-1].max(axis=1) <= by_level[1:].min(axis=1)).all()  # each level rougher than the last
    assert by_level[0].max() < 0.05 < by_level[-1].max()
    state = jax.jit(env.reset)(jax.random.key_data(jax.random.key(0)))
    assert int(state.info["level"]) == 0  # initial_levels = 1
    assert np.linalg.norm(np.asarray(env.level_xy[0]) - np.asarray(state.info["spawn_xy"]), axis=1).min() < 1e-5


def test_on_the_locomotion_world_an_env_starts_on_a_patch_of_its_level_standing_on_the_platform():
    env = LocomotionEnv(LocomotionConfig(spawn_points=40, episode_s=0.2,
                                         curriculum=Curriculum(levels=10, initial_levels=10)), backend="mujoco")
    c = WorldConfig().curriculum
    states = _rollout(env, n_envs=8, n_steps=2 * env.cfg.episode_ticks)
    levels = np.concatenate([np.asarray(s.info["level"]) for s in states])
    spawn_xy = np.concatenate([np.asarray(s.info["spawn_xy"]) for s in states])
    assert len(set(levels.tolist())) > 3  # initial_levels = 10: all over the grid
    row = np.floor((spawn_xy[:, 1] - env.world.origin[1] - WorldConfig().border_m) / c.patch_m).astype(int)
    np.testing.assert_array_equal(row, levels)  # row l of the grid is level l
    qpos = jax.vmap(lambda p: env.physics.qpos_qvel(p)[0])(states[0].pipeline_state)
    ground = np.asarray(height_at(env.grid, qpos[:, :2]))
    assert np.all(np.abs(ground - np.asarray(height_at(env.grid, states[0].info["spawn_xy"]))) < 0.05)
    assert np.all(np.asarray(qpos[:, 2]) - ground > 0.3)  # standing on the platform, in a pit or on a pyramid


def test_every_restart_spawns_on_its_level():
    env = LocomotionEnv(dataclasses.replace(PLANE, curriculum=Curriculum(levels=4, initial_levels=4)),
                        backend="mujoco")
    for state in _rollout(env, n_envs=4, n_steps=2 * env.cfg.episode_ticks):
        for xy, level in zip(np.asarray(state.info["spawn_xy"]), np.asarray(state.info["level"])):
            assert np.linalg.norm(np.asarray(env.level_xy[level]) - xy, axis=1).min() < 1e-5


def test_the_networks_read_observations_standardised_with_a_guarded_std_and_clipped():
    from brax.training.acme import running_statistics, specs

    from fdm_jax.robots.policy import PolicyNetwork

    stats = running_statistics.init_state(specs.Array((3,), jnp.dtype("float32")))
    stats = stats.replace(mean=jnp.array([0.0, 1.0, 0.0]), std=jnp.array([1e-6, 2.0, 1e-6]))
    obs = jnp.array([0.5, 5.0, 0.001])
    guarded = PolicyNetwork().normalize(obs, stats)
    np.testing.assert_allclose(guarded, [10.0, 4.0 / 2.01, 0.001 / 0.010001], rtol=1e-4)  # a flat cell moved 0.5
    plain = PolicyNetwork(obs_std_guard=0.0, obs_clip=None)  # brax's own normaliser
    np.testing.assert_allclose(plain.normalize(obs, stats), running_statistics.normalize(obs, stats), rtol=1e-6)


def test_the_commanded_displacement_of_a_full_circle_is_back_at_the_start():
    xy, yaw = jnp.zeros(2), jnp.asarray(0.3)
    command, dt = jnp.array([0.5, 0.0, 0.5]), 0.02  # 1 m radius, 4 pi s round
    ticks = int(round(4 * np.pi / dt))
    for _ in range(ticks // 2):
        xy, yaw = next_commanded_xy(xy, yaw, command, dt), next_reference_yaw(yaw, command, dt)
    assert float(jnp.linalg.norm(xy)) == pytest.approx(2.0, abs=0.02)  # half way: across the circle
    for _ in range(ticks - ticks // 2):
        xy, yaw = next_commanded_xy(xy, yaw, command, dt), next_reference_yaw(yaw, command, dt)
    assert float(jnp.linalg.norm(xy)) < 0.02  # a path of 2 pi m, and back where it began


def test_an_episode_moves_its_env_up_down_or_round_the_curriculum():
    cfg = Curriculum(levels=5, promote_m=4.0, demote_fraction=0.5)
    key = jax.random.key(0)
    level = jnp.asarray(2, jnp.int32)
    assert int(next_level(cfg, level, jnp.asarray(4.5), jnp.asarray(10.0), key)) == 3  # walked far: up
    assert int(next_level(cfg, level, jnp.asarray(2.0), jnp.asarray(10.0), key)) == 1  # under half: down
    assert int(next_level(cfg, level, jnp.asarray(3.0), jnp.asarray(5.0), key)) == 2  # neither
    assert int(next_level(cfg, jnp.asarray(0, jnp.int32), jnp.asarray(0.0), jnp.asarray(5.0), key)) == 0
    past_top = [int(next_level(cfg, jnp.asarray(4, jnp.int32), jnp.asarray(5.0), jnp.asarray(5.0), jax.random.key(k)))
                for k in range(20)]
    assert set(past_top) <= set(range(5)) and len(set(past_top)) > 1  # a random level, as legged_gym's
    with pytest.raises(ValueError, match="1 <= initial_levels <= levels"):
        Curriculum(levels=3, initial_levels=4)


def test_host_tick_is_the_mujoco_backend_to_float32():
    env = _plane_env("mujoco")
    host = MujocoBackend(env.model, nthread=1)
    tick = HostTick(env.model, nthread=1)
    qpos = np.asarray(env.platform.initial_qpos(jnp.zeros(2), jnp.zeros(()), jnp.zeros(())))[None]
    qvel = np.zeros((1, env.model.nv))
    np.testing.assert_allclose(np.asarray(jax.vmap(tick.init_one)(jnp.asarray(qpos), jnp.asarray(qvel))),
                               host.init(qpos, qvel), atol=1e-6)
    ctrl = np.full((1, env.model.nu), 0.1)
    batched = jax.jit(jax.vmap(tick.advance_one))(jnp.asarray(host.init(qpos, qvel), jnp.float32), jnp.asarray(ctrl))
    np.testing.assert_allclose(np.asarray(batched), host.advance(host.init(qpos, qvel), ctrl), atol=1e-4)
    assert tick.nstate == mujoco.mj_stateSize(env.model, mujoco.mjtState.mjSTATE_FULLPHYSICS)


def test_zero_action_walks_the_scripted_trot():
    """A residual policy at zero tracks a forward command as the trot does: it moves forward, upright."""
    env = LocomotionEnv(LocomotionConfig(world="plane", spawn_points=16, episode_s=10.0), backend="mujoco")
    states = _rollout(env, n_envs=4, n_steps=100)
    assert float(sum(s.done.sum() for s in states[1:])) == 0.0
    assert float(jnp.mean(states[-1].metrics["tracking_lin_vel"])) > 0.3


def test_velocity_is_tracked_in_the_commanded_heading_not_the_base_frame():
    """A robot that turned 90 deg and walks its commanded 0.5 m/s forward along its new heading is not
    tracking a straight command; the reference heading turns exactly by the commanded yaw rates."""
    from fdm_jax.robots import sensors

    env = _plane_env("mujoco")
    qpos = env.platform.initial_qpos(jnp.zeros(2), jnp.asarray(jnp.pi / 2), jnp.zeros(()))
    qvel = jnp.zeros(env.model.nv).at[:2].set(jnp.array([0.0, 0.5]))  # world frame: along its turned heading
    base = sensors.base_kinematics(qpos, qvel)
    command, zeros = jnp.array([0.5, 0.0, 0.0]), jnp.zeros(12)

    def tracking(ref_yaw):
        return float(env._reward_terms(base, qpos, qvel, zeros, zeros, zeros, command, ref_yaw, jnp.zeros(4),
                                       jnp.zeros(4, bool), jnp.asarray(False))["tracking_lin_vel"])
    assert tracking(jnp.pi / 2) == pytest.approx(1.0)  # commanded that heading: perfect
    assert tracking(0.0) == pytest.approx(float(jnp.exp(-0.5 / env.cfg.rewards.tracking_sigma)), rel=1e-5)
    states = _rollout(env, n_envs=2, n_steps=30)
    for before, after in zip(states[:-1], states[1:]):
        if bool(jnp.any(after.done)):
            break
        np.testing.assert_allclose(after.info["ref_yaw"] - before.info["ref_yaw"],
                                   before.info["command"][:, 2] * 0.02, atol=1e-6)


def test_shim_replicates_along_a_new_axis_for_pmap():
    brax_compat.install()
    tree = {"a": jnp.arange(3.0), "b": jnp.ones((2, 2))}
    replicated = jax.device_put_replicated(tree, jax.local_devices()[:1])
    assert replicated["a"].shape == (1, 3) and replicated["b"].shape == (1, 2, 2)
    np.testing.assert_allclose(jax.pmap(lambda t: t["a"] * 2)(replicated), [[0.0, 2.0, 4.0]])
    with pytest.raises(ValueError, match="at least one device"):
        brax_compat.device_put_replicated(tree, [])


TINY_PPO = PolicyTrainConfig(
    env=PLANE,
    ppo=PPOConfig(num_timesteps=640, chunk_steps=320, num_envs=16, unroll_length=5, batch_size=16,
                  num_minibatches=4, num_updates_per_batch=1, evals_per_chunk=1, num_eval_envs=4))


@pytest.fixture(scope="module")
def tiny_policy(tmp_path_factory):
    out = tmp_path_factory.mktemp("policy")
    return out, train_policy(TINY_PPO, out, backend="mujoco", commit="abc1234", progress=False)


def test_two_ppo_chunks_train_checkpoint_and_save_a_loadable_policy(tiny_policy):
    out, meta = tiny_policy
    assert meta["total_steps"] >= TINY_PPO.ppo.num_timesteps and meta["commit"] == "abc1234" and meta["complete"]
    totals = [json.loads(p.read_text())["total_steps"] for p in sorted(out.glob("chunks/*/done.json"))]
    assert len(totals) == 2 and 0 < totals[0] < totals[1] == meta["total_steps"]
    assert all(np.isfinite(point["eval/episode_reward"]) for point in meta["curve"])
    lines = [json.loads(line) for line in (out / "progress.jsonl").read_text().splitlines()]
    episodes = [line for line in lines if "episode/curriculum_level" in line]
    assert episodes and all(line["episode/curriculum_level"] == 0 and line["episode/walked_m"] > 0
                            for line in episodes)  # the training episodes' curriculum, logged
    act, loaded = load_policy(out)
    # Each chunk's checkpoint is a policy directory that also holds the value network PPO goes on from.
    normalizer, policy, value = load_training_params(out / "chunks" / "000")
    later = load_training_params(out / "chunks" / "001")
    assert value and jax.tree.structure(policy) == jax.tree.structure(later[1])
    # Chunk 001 went on from chunk 000: its observation statistics count both chunks' samples.
    assert int(later[0].count) > int(normalizer.count) > 0
    assert json.loads((out / "chunks" / "001" / "policy.json").read_text()) == loaded
    with pytest.raises(ValueError, match="value"):
        load_training_params(out)  # the published policy is for acting only
    assert loaded["observation_size"] == _plane_env("mujoco").observation_size
    action = act(jnp.zeros((3, loaded["observation_size"])))
    assert action.shape == (3, 12) and bool(jnp.all(jnp.isfinite(action)))
    assert loaded["train_config"]["network"]["init_noise_std"] == TINY_PPO.network.init_noise_std


def test_a_finished_run_resumes_without_training_and_refuses_other_settings(tiny_policy, tmp_path):
    out, meta = tiny_policy
    before = (out / "progress.jsonl").read_text()
    assert train_policy(TINY_PPO, out, backend="mujoco", commit="abc1234", progress=False)["total_steps"] == \
        meta["total_steps"]
    assert (out / "progress.jsonl").read_text() == before
    other = PolicyTrainConfig(env=PLANE, ppo=TINY_PPO.ppo.__class__(**{**TINY_PPO.ppo.__dict__, "seed": 1}))
    with pytest.raises(ValueError, match="another training config"):
        train_policy(other, out, backend="mujoco", progress=False)
    older = tmp_path / "older"
    older.mkdir()
    saved = json.loads((out / "train_config.json").read_text())
    del saved["env_revision"]  # a run made under the env's earlier semantics
    (older / "train_config.json").write_text(json.dumps(saved))
    with pytest.raises(ValueError, match="another training config"):
        train_policy(TINY_PPO, older, backend="mujoco", progress=False)
    # A finished run copied without its published policy publishes it again from its last chunk.
    copied = tmp_path / "copied"
    shutil.copytree(out, copied)
    (copied / "policy.json").unlink()
    (copied / "policy.msgpack").unlink()
    assert train_policy(TINY_PPO, copied, backend="mujoco", commit="abc1234", progress=False) == meta
    # Killed before its last chunk was done, a run goes on from the chunk before, with what the killed call
    # logged after that chunk trained again and logged once.
    interrupted = tmp_path / "interrupted"
    shutil.copytree(out, interrupted)
    (interrupted / "chunks" / "001" / "done.json").unlink()
    resumed = train_policy(TINY_PPO, interrupted, backend="mujoco", commit="abc1234", progress=False)
    assert resumed["total_steps"] == meta["total_steps"] and resumed["complete"]
    evals = [line["total_steps"] for line in map(json.loads, (interrupted / "progress.jsonl").read_text().splitlines())
             if "eval/episode_reward" in line]
    assert evals == [point["total_steps"] for point in meta["curve"]] == [0, 320, 640]
    # A finished chunk without its checkpoint (a run of brax's orbax step directories) is refused by name.
    shutil.rmtree(copied / "chunks" / "001")
    (copied / "chunks" / "000" / "policy.msgpack").unlink()
    with pytest.raises(FileNotFoundError, match="without its checkpoint"):
        train_policy(TINY_PPO, copied, backend="mujoco", progress=False)


def test_configs_name_what_is_wrong(tmp_path):
    with pytest.raises(ValueError, match="multiple of num_envs"):
        PPOConfig(num_envs=512, batch_size=100, num_minibatches=3)
    with pytest.raises(ValueError, match="quadruped_quiet"):
        platform_config("wheeled")
    assert not platform_config("quadruped_quiet").env.residual.perceptive
    with pytest.raises(FileNotFoundError, match="train-policy"):
        load_policy(tmp_path)


def _zeroed_policy(source, out):
    """The policy of `source` with its output layer zeroed: it always acts 0 (a zero mean)."""
    from flax import serialization

    from fdm_jax.robots.policy import POLICY_FILE, META_FILE

    state = serialization.msgpack_restore((source / POLICY_FILE).read_bytes())
    layers = state["policy"]["params"]
    layers["Dense_0"] = {k: np.zeros_like(v) for k, v in layers["Dense_0"].items()}  # the mean head
    out.mkdir()
    (out / POLICY_FILE).write_bytes(serialization.msgpack_serialize(state))
    (out / META_FILE).write_text((source / META_FILE).read_text())
    return out


def test_a_learned_platform_drives_the_simulator_and_acting_zero_is_the_scripted_trot(tiny_policy, tmp_path):
    from fdm_jax.robots.platforms import learned_platform
    from fdm_jax.sim.rollout import Simulator
    from fdm_jax.terrain.worlds import build_world

    world = build_world("plane", 3)
    zero = learned_platform("quadruped", _zeroed_policy(tiny_policy[0], tmp_path / "zero"))
    runs = {}
    for name, platform in (("scripted", "quadruped_scripted"), ("zero", zero),
                           ("trained", learned_platform("quadruped", tiny_policy[0]))):
        sim = Simulator(platform, world, backend="mujoco")
        qpos, qvel = sim.standing(np.array([[0.0, 0.0], [2.0, 1.0]]), np.zeros(2))
        runs[name] = sim.run(qpos, qvel, lambda t: np.array([[0.6, 0.0, 0.2], [0.3, 0.1, 0.0]], np.float32), 50)
    for key in ("pos_world", "proprio", "failed"):
        np.testing.assert_array_equal(runs["zero"][key], runs["scripted"][key])
    assert np.all(np.isfinite(runs["trained"]["pos_world"]))
    assert not np.array_equal(runs["trained"]["proprio"], runs["scripted"]["proprio"])
    with pytest.raises(ValueError, match="quadrupeds"):
        learned_platform("wheeled", tiny_policy[0])
    with pytest.raises(FileNotFoundError, match="train-policy"):
        learned_platform("quadruped", tmp_path)


def test_randomised_variants_differ_in_friction_and_mass_and_step_per_row():
    from fdm_jax.locomotion.env import Randomisation, randomised_models
    from fdm_jax.robots.learned import standing_joints

    env = _plane_env("mujoco")
    variants = randomised_models(env.model, Randomisation(variants=3, seed=1))
    base = mujoco.mj_name2id(env.model, mujoco.mjtObj.mjOBJ_BODY, "base")
    frictions = {round(float(v.geom_friction[0, 0]), 6) for v in variants}
    assert len(frictions) == 3 and all(0.5 <= f / env.model.geom_friction[0, 0] <= 1.25 for f in frictions)
    assert all(abs(v.body_mass[base] - env.model.body_mass[base]) <= 1.0 for v in variants)
    assert np.array_equal(env.model.geom_friction, LocomotionEnv(PLANE, backend="mujoco").model.geom_friction)
    # Rows on different variants part ways from the same state; rows on the same variant do not.
    tick = HostTick(env.model, nthread=1, variants=variants[:2])
    qpos = np.asarray(env.platform.initial_qpos(jnp.zeros(2), jnp.zeros(()), jnp.zeros(())))
    state = np.tile(np.asarray(tick.init_one(jnp.asarray(qpos), jnp.zeros(env.model.nv))), (3, 1))
    ctrl = np.tile(np.asarray(standing_joints(env.platform.robot)) + 0.3, (3, 1)).astype(np.float32)
    for _ in range(10):
        state = tick._host(state, ctrl, np.array([0, 1, 0]))
    assert np.array_equal(state[0], state[2]) and not np.array_equal(state[0], state[1])
    # A training batch spreads its envs over the variants, and each env keeps its variant across restarts.
    wrapped = wrap_for_training(env, 10)
    batch = jax.jit(wrapped.reset)(jax.random.split(jax.random.PRNGKey(0), 20))
    np.testing.assert_array_equal(batch.info["variant"], np.arange(20) % env.cfg.randomisation.variants)
    restarted = jax.jit(jax.vmap(env.restart))(batch.replace(done=jnp.ones(20)))
    np.testing.assert_array_equal(restarted.info["variant"], batch.info["variant"])


SLIDING_BOX = """<mujoco><option timestep="0.005"/><worldbody><geom type="plane" size="5 5 .1"/>
<body pos="0 0 .1"><freejoint name="free"/><geom type="box" size=".1 .1 .1" mass="1"/></body></worldbody>
<actuator><motor joint="free" gear="1 0 0 0 0 0"/></actuator></mujoco>"""


@pytest.mark.parametrize("backend", ["mujoco", "mjx"])
def test_each_physics_path_steps_an_env_on_its_own_variant(backend):
    """A box sliding along the ground stops sooner on the variant with more friction, on both paths; an env
    given no variant steps the model itself."""
    from fdm_jax.locomotion.env import Randomisation, randomised_models
    from fdm_jax.sim.backends import MjxBackend

    def physics_of(model, variants=()):
        return MjxBackend(model, variants=variants) if backend == "mjx" else HostTick(model, nthread=1, variants=variants)

    model = mujoco.MjModel.from_xml_string(SLIDING_BOX)
    variants = randomised_models(model, Randomisation(variants=2, friction_scale=(0.2, 1.0), seed=0))
    frictions = [float(v.geom_friction[0, 0]) for v in variants]
    physics = physics_of(model, variants)
    qpos = jnp.tile(jnp.asarray(model.qpos0, jnp.float32), (3, 1))
    qvel = jnp.zeros((3, model.nv), jnp.float32).at[:, 0].set(2.0)
    ctrl = jnp.zeros((3, model.nu), jnp.float32)
    state = jax.jit(jax.vmap(physics.init_one))(qpos, qvel)  # MJX outside jit runs op by op: a minute
    step = jax.jit(jax.vmap(physics.advance_one))
    moved = state
    for _ in range(15):
        moved = step(moved, ctrl, jnp.array([0, 1, 0]))
    x = np.asarray(physics.qpos_qvel(moved)[0][:, 0])
    assert x[0] == x[2] and x[0] != x[1] and (x[0] > x[1]) == (frictions[0] < frictions[1])
    plain, unrandomised = physics_of(model, variants), physics_of(model)
    stepped = [np.asarray(p.qpos_qvel(jax.jit(jax.vmap(p.advance_one))(state, ctrl))[0]) for p in (plain, unrandomised)]
    np.testing.assert_array_equal(stepped[0], stepped[1])


ROOT = pathlib.Path(__file__).resolve().parents[1]
COMMITTED = ROOT / "experiments/results/locomotion"


def test_the_default_quadruped_walks_10_s_on_a_plane_with_its_committed_policy():
    from fdm_jax.robots.platforms import LearnedQuadruped
    from fdm_jax.sim.rollout import Simulator
    from fdm_jax.terrain.worlds import build_world

    sim = Simulator("quadruped", build_world("plane", 4), backend="mujoco")
    assert isinstance(sim.platform.robot, LearnedQuadruped)
    qpos, qvel = sim.standing(np.array([[0.0, 0.0], [1.0, 1.0], [-1.0, 2.0], [2.0, -1.0]]), np.zeros(4))
    records = sim.run(qpos, qvel, lambda t: np.tile(np.array([[0.6, 0.0, 0.2]], np.float32), (4, 1)), 500)
    assert not records["failed"].any() and records["valid"][:, -1].all()
    travelled = np.linalg.norm(records["pos_world"][:, -1, :2] - records["pos_world"][:, 0, :2], axis=-1)
    assert np.all(travelled > 2.0)


def test_the_default_quadrupeds_policy_is_one_the_locomotion_page_measured():
    """The packaged policy acts as the page's chosen checkpoint does: the page's figures are its figures."""
    from fdm_jax.robots.platforms import POLICIES
    from fdm_jax.robots.policy import load_policy

    page = json.loads((COMMITTED / "results.json").read_text())
    packaged, meta = load_policy(POLICIES / "quadruped")
    measured = [p for p in page["policies"].values() if p["total_steps"] == meta["total_steps"]]
    assert len(measured) == 1 and measured[0]["commit"] == meta["commit"]
    act, _ = load_policy(ROOT / measured[0]["path"])
    obs = jax.random.normal(jax.random.PRNGKey(0), (16, meta["observation_size"]))
    np.testing.assert_array_equal(packaged(obs), act(obs))


def _untrained(network, observation_size: int, action_size: int):
    """(networks, make_inference_fn, normaliser, policy parameters) of an untrained policy of `network`."""
    from fdm_jax.robots.policy import _initial, _ppo_networks

    networks = network.factory()(observation_size, action_size)
    return (networks, _ppo_networks().make_inference_fn(networks), _initial(networks, observation_size, "normalizer"),
            _initial(networks, observation_size, "policy"))


def test_an_untrained_policy_acts_near_zero_with_the_configured_noise():
    """PPO starts from the scripted trot: the fresh mean head acts close to 0, the noise is init_noise_std."""
    from fdm_jax.robots.policy import PolicyNetwork

    network = PolicyNetwork()
    networks, make_policy, normalizer, policy = _untrained(network, 50, 12)
    obs = 3.0 * jax.random.normal(jax.random.PRNGKey(1), (64, 50))
    mean = make_policy((normalizer, policy), deterministic=True)(obs, jax.random.PRNGKey(0))[0]
    assert float(jnp.abs(mean).max()) < 0.05
    logits = networks.policy_network.apply(normalizer, policy, obs)
    std = networks.parametric_action_distribution.create_dist(logits).scale
    np.testing.assert_allclose(std, network.init_noise_std, rtol=1e-6)


def test_the_policys_mean_stays_inside_the_action_clip_however_large_its_weights():
    from fdm_jax.robots.policy import PolicyNetwork

    obs = 3.0 * jax.random.normal(jax.random.PRNGKey(1), (64, 50))
    means = {}
    for bound in (1.0, None):
        _, make_policy, normalizer, policy = _untrained(PolicyNetwork(mean_init_scale=1e6, mean_bound=bound), 50, 12)
        means[bound] = np.abs(np.asarray(make_policy((normalizer, policy), deterministic=True)(obs, jax.random.PRNGKey(0))[0]))
    assert means[1.0].max() < 1.0 and np.median(means[1.0]) > 0.9  # squashed against the clip, not past it
    assert means[None].max() > 10.0  # what the bound prevents


def test_the_learned_controller_clips_the_policys_action(tmp_path, tiny_policy):
    """However large the policy's mean, the joint targets stay within action_scale of the trot's."""
    from flax import serialization

    from fdm_jax.robots import get_platform, learned, trot
    from fdm_jax.robots.policy import POLICY_FILE
    from fdm_jax.terrain.worlds import build_world

    out = _zeroed_policy(tiny_policy[0], tmp_path / "loud")
    state = serialization.msgpack_restore((out / POLICY_FILE).read_bytes())
    state["policy"]["params"]["Dense_0"]["bias"] = np.full(12, 7.0, np.float32)
    (out / POLICY_FILE).write_bytes(serialization.msgpack_serialize(state))
    meta = json.loads((out / "policy.json").read_text())
    meta["train_config"]["network"]["mean_bound"] = None  # a mean of 7, which only the clip bounds
    (out / "policy.json").write_text(json.dumps(meta))
    robot = get_platform("quadruped_scripted").robot
    grid = build_world("plane", 0).grid()
    qpos = robot.initial_qpos(jnp.zeros(2), jnp.zeros(()), jnp.zeros(()))
    qvel, command = jnp.zeros(18), jnp.array([0.5, 0.0, 0.0])
    state, ctrl = learned.learned_step(robot, str(out), learned.learned_init(robot, qpos), qpos, qvel, command, grid)
    _, trot_ctrl = trot.trot_step(robot.gait, robot.geometry, trot.trot_init(robot.gait, robot.geometry, qpos),
                                  qpos, qvel, command, grid)
    scale = learned.residual_config_of(json.loads((out / "policy.json").read_text())).action_scale
    np.testing.assert_allclose(ctrl - trot_ctrl, scale, rtol=1e-5)
    np.testing.assert_array_equal(state.action, 1.0)
