"""The Kim et al. baseline: layout, shapes, BatchNorm modes, loss, and that it learns command-dependent motion."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from fdm_jax.models import kim
from fdm_jax.models.const_vel import ConstantVelocityModel
from fdm_jax.train.synthetic import half_command_windows

HORIZON, HISTORY = 10, 10
BLOCKED_CLEARANCE = 0.4  # lidar reading below which the synthetic robot fails


def synthetic_windows(n: int, seed: int) -> dict:
    """Windows whose motion is a known function of the commands and whose failure one of the lidar.

    The robot achieves half of every commanded twist (`half_command_windows`); here every ray reads the
    same clearance, drawn uniformly, and a window fails from step 5 on where it is below BLOCKED_CLEARANCE.
    """
    windows = dict(half_command_windows(n, seed).arrays)
    rng = np.random.default_rng(seed)
    clearance = rng.uniform(0.0, 1.0, (n, 1))
    windows["lidar"] = np.clip(clearance + rng.normal(0.0, 0.02, (n, kim.LIDAR_RAYS)), 0.0, 1.0).astype(np.float32)
    windows["future_failure"] = np.zeros((n, HORIZON), bool)
    windows["future_failure"][clearance[:, 0] < BLOCKED_CLEARANCE, 4:] = True
    return windows


@functools.partial(jax.jit, static_argnames="model")
def predict(model, variables, inputs):
    return kim.predictions(kim.apply_eval(model, variables, inputs))


def count_params(variables) -> int:
    return sum(int(p.size) for p in jax.tree_util.tree_leaves(variables["params"]))


@pytest.fixture(scope="module")
def model():
    return kim.KimFDM(kim.KimConfig())


@pytest.fixture(scope="module")
def windows():
    return synthetic_windows(8, seed=0)


@pytest.fixture(scope="module")
def variables(model, windows):
    return kim.init_variables(model, jax.random.key(0), windows)


def test_parameter_count_matches_the_listed_architecture(variables):
    def dense(i, o):
        return i * o + o

    def batch_norm(f):
        return 2 * f

    state_encoder = (dense(450, 256) + dense(256, 256) + batch_norm(256) + dense(256, 128) + batch_norm(128)
                     + dense(128, 128) + batch_norm(128) + dense(128, 100))
    command_encoder = dense(3, 32) + dense(32, 64)
    lstm = sum(4 * 100 * (i + 100) + 2 * 4 * 100 for i in (64, 100))  # PyTorch layout: two biases per layer
    head_hidden = dense(100, 64) + dense(64, 32) + batch_norm(32) + dense(32, 16) + batch_norm(16)
    heads = 2 * head_hidden + dense(16, 1) + dense(16, 2)
    assert count_params(variables) == state_encoder + command_encoder + lstm + heads == 412407


def test_observation_is_history_with_yaw_then_lidar():
    history_state = np.zeros((1, HISTORY, 5), np.float32)
    history_state[0, :, 0] = np.arange(HISTORY)  # x
    history_state[0, :, 2:4] = [np.sin(0.3), np.cos(0.3)]
    base_vel = np.tile(np.arange(6, dtype=np.float32), (1, HISTORY, 1))
    lidar = np.full((1, kim.LIDAR_RAYS), 0.7, np.float32)

    obs = np.asarray(kim.kim_observation(history_state, base_vel, lidar))

    assert obs.shape == (1, HISTORY * kim.HISTORY_FEATURES + kim.LIDAR_RAYS) == (1, 450)
    per_step = obs[0, : HISTORY * kim.HISTORY_FEATURES].reshape(HISTORY, kim.HISTORY_FEATURES)
    np.testing.assert_allclose(per_step[:, 0], np.arange(HISTORY))
    np.testing.assert_allclose(per_step[:, 2], 0.3, atol=1e-6)
    np.testing.assert_allclose(per_step[:, 3:], np.tile(np.arange(6), (HISTORY, 1)))
    np.testing.assert_allclose(obs[0, -kim.LIDAR_RAYS :], 0.7)


def test_output_shapes_and_positions_are_summed_displacements(model, variables, windows):
    out = kim.apply_eval(model, variables, windows)
    assert out.collision_logit.shape == (8, HORIZON)
    assert out.displacement.shape == out.position.shape == (8, HORIZON, 2)
    np.testing.assert_allclose(out.position, np.cumsum(out.displacement, axis=1), rtol=1e-5, atol=1e-5)


def test_predictions_give_the_common_interface(model, variables, windows):
    pose, prob = predict(model, variables, kim.kim_inputs(windows))
    assert pose.shape == (8, HORIZON, 4) and prob.shape == (8, HORIZON)
    np.testing.assert_array_equal(pose[..., 2], 0.0)  # no yaw predicted: sin 0, cos 1
    np.testing.assert_array_equal(pose[..., 3], 1.0)
    assert np.all((prob >= 0) & (prob <= 1))
    assert np.all(np.diff(prob, axis=1) >= 0)  # running max of the per-step probabilities


def test_evaluation_does_not_depend_on_the_rest_of_the_batch(model, variables, windows):
    together = kim.apply_eval(model, variables, windows)
    alone = kim.apply_eval(model, variables, {k: v[:1] for k, v in windows.items()})
    np.testing.assert_allclose(alone.position, together.position[:1], rtol=1e-5, atol=1e-5)


def test_training_updates_batch_statistics_and_drops_out(model, variables, windows):
    out_a, collections = kim.apply_train(model, variables, windows, jax.random.key(1))
    out_b, _ = kim.apply_train(model, variables, windows, jax.random.key(2))
    assert set(collections) == {"batch_stats"}
    before = variables["batch_stats"]["state_encoder"]["BatchNorm_0"]["mean"]
    assert not np.allclose(collections["batch_stats"]["state_encoder"]["BatchNorm_0"]["mean"], before)
    assert not np.allclose(out_a.position, out_b.position)


def test_missing_input_field_is_named(model, variables, windows):
    with pytest.raises(ValueError, match="lidar"):
        kim.apply_eval(model, variables, {k: v for k, v in windows.items() if k != "lidar"})


def test_build_checks_the_history_shapes():
    shapes = {"history_state": (10, 5), "history_base_vel": (10, 6), "lidar": (360,), "commands": (10, 3)}
    assert isinstance(kim.build(kim.KimConfig(), shapes), kim.KimFDM)
    with pytest.raises(ValueError, match="history_base_vel"):
        kim.build(kim.KimConfig(), {**shapes, "history_base_vel": (10, 3)})


def test_loss_is_weighted_bce_of_the_horizon_max_plus_summed_squared_error():
    logits = jnp.array([[-2.0, 1.0, -3.0], [-1.0, -4.0, -2.0]])
    position = jnp.zeros((2, 3, 2)).at[0, :, 0].set(1.0)
    outputs = kim.KimOutputs(logits, position, position)
    true_pose = jnp.zeros((2, 3, 4))
    failure = jnp.array([[False, False, True], [False, False, False]])
    cfg = kim.KimLossConfig()

    loss, terms = kim.kim_loss(outputs, true_pose, failure, cfg)

    def bce(logit, label):
        p = 1 / (1 + np.exp(-logit))
        return -(label * np.log(p) + (1 - label) * np.log(1 - p))

    expected_bce = (bce(1.0, 1) + bce(-1.0, 0)) / 2
    expected_position = (3 * 1.0 + 0.0) / 2  # sample 0 is 1 m off in x at each of 3 steps
    assert terms["collision"] == pytest.approx(expected_bce, rel=1e-5)
    assert terms["position"] == pytest.approx(expected_position, rel=1e-5)
    assert loss == pytest.approx(2.0 * expected_bce + 1.7 * expected_position, rel=1e-5)

    weighted, weighted_terms = kim.kim_loss(outputs, true_pose, failure, cfg, sample_weight=jnp.array([0.0, 1.0]))
    assert weighted_terms["position"] == pytest.approx(0.0, abs=1e-7)
    assert weighted_terms["collision"] == pytest.approx(bce(-1.0, 0), rel=1e-5)


def test_learns_command_dependent_motion_and_lidar_failures(model):
    rng = np.random.default_rng(1)
    train, test = synthetic_windows(2048, seed=1), synthetic_windows(512, seed=2)
    variables = kim.init_variables(model, jax.random.key(3), test)
    # A higher rate than the baseline's 3e-4 keeps this test short; the same loss and modes are trained.
    optimizer = optax.adam(1e-3)
    opt_state = optimizer.init(variables["params"])

    @jax.jit
    def train_step(variables, opt_state, batch, key):
        def loss_fn(params):
            outputs, collections = kim.apply_train(model, {**variables, "params": params}, batch, key)
            loss, _ = kim.kim_loss(outputs, batch["future_pose"], batch["future_failure"], kim.KimLossConfig())
            return loss, collections

        (_, collections), grads = jax.value_and_grad(loss_fn, has_aux=True)(variables["params"])
        updates, opt_state = optimizer.update(grads, opt_state)
        return {**collections, "params": optax.apply_updates(variables["params"], updates)}, opt_state

    key = jax.random.key(4)
    for _ in range(300):
        idx = rng.choice(len(train["commands"]), 128, replace=False)
        key, step_key = jax.random.split(key)
        variables, opt_state = train_step(variables, opt_state, {k: v[idx] for k, v in train.items()}, step_key)

    def final_error(pose):
        return np.linalg.norm(pose[:, -1, :2] - test["future_pose"][:, -1, :2], axis=-1).mean()

    pose, prob = predict(model, variables, kim.kim_inputs(test))
    const_vel_pose, _ = ConstantVelocityModel().predict(test)
    assert final_error(pose) < 0.5 * final_error(const_vel_pose)
    accuracy = np.mean((prob.max(axis=1) > 0.5) == test["future_failure"].any(axis=1))
    assert accuracy > 0.9  # the base rate of failing windows is 0.4
