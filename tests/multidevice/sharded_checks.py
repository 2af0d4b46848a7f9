"""Checks that need two devices, run by tests/test_parallel.py in a process of their own: JAX fixes its device
count when it starts, and the suite's other processes run on one. Not collected by the suite itself (the
file name does not match test_*.py)."""

import os
import pathlib

from fdm_jax import parallel

parallel.use_cpu_devices(2)  # before anything computes

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from fdm_jax.locomotion.env import LocomotionConfig, LocomotionEnv  # noqa: E402
from fdm_jax.locomotion.train import PolicyTrainConfig, PPOConfig, train_policy  # noqa: E402
from fdm_jax.models.runs import load_model  # noqa: E402
from fdm_jax.robots.policy import load_policy  # noqa: E402
from fdm_jax.sim.backends import HostTick  # noqa: E402
from fdm_jax.sim.rollout import Simulator  # noqa: E402
from fdm_jax.terrain import build_world  # noqa: E402
from fdm_jax.train.losses import FDMLossConfig  # noqa: E402
from fdm_jax.train.synthetic import SMALL_FDM_CONFIG, half_command_windows  # noqa: E402
from fdm_jax.train.trainer import TrainConfig, fit  # noqa: E402

# Where the two-device run is left for the caller to resume on one device.
OUT = pathlib.Path(os.environ["FDM_SHARDED_OUT"])
TRAIN = TrainConfig(epochs=1, batch_size=16, eval_batch_size=10, progress=False)


def test_the_process_has_two_devices():
    assert len(jax.devices()) == 2


def _fit(devices: int, run_dir: pathlib.Path) -> dict:
    data = half_command_windows(48, seed=0)
    return fit("fdm", SMALL_FDM_CONFIG, FDMLossConfig(), TRAIN, data, np.arange(32), data, np.arange(32, 48),
               run_dir, mesh=parallel.device_mesh(devices))


def test_training_on_two_devices_equals_one():
    one, two = _fit(1, OUT / "one_device"), _fit(2, OUT / "two_devices")
    for name in ("train_loss", "val_loss", "val_final_error_m", "val_accuracy"):
        assert two["last"][name] == pytest.approx(one["last"][name], rel=1e-5, abs=1e-6), name
    weights = [load_model(OUT / run).variables for run in ("one_device", "two_devices")]
    gaps = jax.tree.leaves(jax.tree.map(lambda a, b: float(np.max(np.abs(np.asarray(a) - np.asarray(b)))), *weights))
    assert max(gaps) < 1e-5


def test_a_batch_that_does_not_split_is_refused(tmp_path):
    data = half_command_windows(48, seed=0)
    with pytest.raises(ValueError, match="--batch-size 15 does not split over 2 devices"):
        fit("fdm", SMALL_FDM_CONFIG, FDMLossConfig(), TrainConfig(epochs=1, batch_size=15, progress=False), data,
            np.arange(32), data, np.arange(32, 48), tmp_path / "run", mesh=parallel.device_mesh(2))


def test_mjx_envs_split_over_two_devices_give_the_same_records():
    world = build_world("plane", 0)
    commands = np.random.default_rng(0).uniform(-1, 1, (20, 4, 3)).astype(np.float32)
    records = []
    for mesh in (None, parallel.device_mesh(2)):
        sim = Simulator("quadruped_scripted", world, "mjx", mesh=mesh)
        qpos, qvel = sim.spawn(0, 4)
        records.append(sim.run(qpos, qvel, lambda t: commands[t], len(commands), respawn=sim.spawn_pool(1, 4, 2)))
    one, two = records
    assert one.keys() == two.keys()
    for name in one:
        if one[name].dtype == bool or np.issubdtype(one[name].dtype, np.integer):
            np.testing.assert_array_equal(two[name], one[name], err_msg=name)
        else:  # the sum order of XLA's partitioned program differs
            np.testing.assert_allclose(two[name], one[name], rtol=1e-4, atol=1e-4, err_msg=name)


PLANE = LocomotionConfig(world="plane", spawn_points=16, episode_s=0.2)


def test_mujoco_c_called_back_from_two_devices_steps_as_on_one():
    """Under pmap each device calls MuJoCo C on its own thread; the shared thread pool must not mix them."""
    env = LocomotionEnv(PLANE, backend="mujoco")
    tick = HostTick(env.model, nthread=2)
    spawn = jax.vmap(lambda xy: env.platform.initial_qpos(xy, jnp.zeros(()), jnp.zeros(())))(
        jnp.asarray(env.level_xy.reshape(-1, 2)[:8]))
    state = jax.vmap(tick.init_one)(spawn, jnp.zeros((8, env.model.nv)))
    ctrl = jnp.asarray(np.random.default_rng(0).uniform(-0.3, 0.3, (8, env.model.nu)), jnp.float32)
    one = jax.jit(jax.vmap(tick.advance_one))(state, ctrl)
    two = jax.pmap(jax.vmap(tick.advance_one))(state.reshape(2, 4, -1), ctrl.reshape(2, 4, -1))
    np.testing.assert_array_equal(np.asarray(two).reshape(8, -1), np.asarray(one))


def test_ppo_trains_on_two_devices_as_brax_runs_it():
    cfg = PolicyTrainConfig(env=PLANE, ppo=PPOConfig(num_timesteps=320, chunk_steps=320, num_envs=16, unroll_length=5,
                                                     batch_size=16, num_minibatches=4, num_updates_per_batch=1,
                                                     evals_per_chunk=1, num_eval_envs=4))
    meta = train_policy(cfg, OUT / "policy", backend="mujoco", commit="abc1234", progress=False, devices=2)
    assert meta["complete"] and meta["total_steps"] >= 320
    act, loaded = load_policy(OUT / "policy")
    action = act(jnp.zeros(loaded["observation_size"]))
    assert action.shape == (loaded["action_size"],) and bool(jnp.all(jnp.isfinite(action)))
