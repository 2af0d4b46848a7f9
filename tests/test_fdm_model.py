"""The FDM architecture (parameter count, ablations, encode-once forecasting), the SE(2) integration shared
with constant velocity, and the loss on constructed targets."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from fdm_jax.models.const_vel import ConstantVelocityModel
from fdm_jax.models.fdm import FDM, FDMConfig, FDMOutputs, InputSpec, count_params
from fdm_jax.geometry import integrate_velocities as _integrate
from fdm_jax.models.integrate import PREDICTION_DT_S, residual_poses
from fdm_jax.models.runs import example_windows
from fdm_jax.train.losses import FDMLossConfig, fdm_loss
from fdm_jax.train.synthetic import half_command_windows, wall_windows


def integrate_velocities(vel_base, dt=PREDICTION_DT_S):
    return _integrate(vel_base, dt)

QUADRUPED = InputSpec(proprio_dim=60)
QUADRUPED_SHAPES = {"history_state": (10, 5), "history_proprio": (10, 60), "height_scan": (60, 46), "commands": (10, 3)}


def init(config: FDMConfig, spec: InputSpec = QUADRUPED):
    model = FDM(config, spec)
    return model, model.init(jax.random.key(0), **example_windows(QUADRUPED_SHAPES | {"history_proprio": (10, spec.proprio_dim)}))


@pytest.fixture(scope="module")
def full_model():
    return init(FDMConfig())


def test_parameter_count_matches_the_paper_listing(full_model):
    _, variables = full_model
    n = count_params(variables["params"])
    # The listing without the authors' energy head: GRU 50,112 (65 inputs) + CNN 389,120 + action 64 + bottleneck
    # 2,212 + forecast GRU 377,856 + state head 174,174 + collision head 82,634.
    assert n == 1_076_172  # the paper's 1,076,364 less the 3 x 64 GRU weights of the contact flag
    assert abs(n - 1.08e6) / 1.08e6 < 0.01


def test_cnn_flattens_the_scan_to_512(full_model):
    model, variables = full_model
    windows = example_windows(QUADRUPED_SHAPES)
    encoding = model.apply(variables, windows["history_state"], windows["history_proprio"], windows["height_scan"],
                           method=FDM.encode_observation)
    assert encoding.shape == (1, 64 + 512 + 4)


def test_proprio_size_comes_from_the_platform():
    _, variables = init(FDMConfig(), InputSpec(proprio_dim=12 + 4 * 4))  # a 4-joint platform
    kernel = variables["params"]["history_encoder"]["layer0_input"]["kernel"]
    assert kernel.shape == (5 + 28, 3 * 64)


@pytest.mark.parametrize("ablation,ignored", [
    ("no_height_scan", "height_scan"), ("no_proprio", "history_proprio"), ("no_state", "history_state"),
])
def test_ablations_ignore_their_input(ablation, ignored):
    model, variables = init(FDMConfig(ablation=ablation))
    rng = np.random.default_rng(0)
    windows = {k: rng.normal(size=(3,) + s).astype(np.float32) for k, s in QUADRUPED_SHAPES.items()}
    changed = {**windows, ignored: windows[ignored] + 1.0}
    out_a = model.apply(variables, **windows)
    out_b = model.apply(variables, **changed)
    np.testing.assert_array_equal(out_a.pose, out_b.pose)
    # The full model does read that input.
    full, full_vars = init(FDMConfig())
    assert not np.allclose(full.apply(full_vars, **windows).pose, full.apply(full_vars, **changed).pose)


def test_encode_once_forecast_many_equals_the_full_call(full_model):
    model, variables = full_model
    rng = np.random.default_rng(1)
    one = {k: rng.normal(size=(1,) + s).astype(np.float32) for k, s in QUADRUPED_SHAPES.items()}
    commands = rng.normal(size=(5, 10, 3)).astype(np.float32)
    encoding = model.apply(variables, one["history_state"], one["history_proprio"], one["height_scan"],
                           method=FDM.encode_observation)
    many = model.apply(variables, encoding, commands, method=FDM.forecast)
    repeated = {k: np.repeat(v, 5, axis=0) for k, v in one.items()}
    full = model.apply(variables, **{**repeated, "commands": commands})
    np.testing.assert_allclose(many.pose, full.pose, atol=1e-5)
    np.testing.assert_allclose(many.failure_logit, full.failure_logit, atol=1e-5)


def test_dropout_acts_only_in_training(full_model):
    model, variables = full_model
    windows = {k: np.ones((2,) + s, np.float32) for k, s in QUADRUPED_SHAPES.items()}
    eval_a = model.apply(variables, **windows)
    eval_b = model.apply(variables, **windows)
    np.testing.assert_array_equal(eval_a.pose, eval_b.pose)
    train_a = model.apply(variables, **windows, train=True, rngs={"dropout": jax.random.key(1)})
    train_b = model.apply(variables, **windows, train=True, rngs={"dropout": jax.random.key(2)})
    assert not np.allclose(train_a.pose, train_b.pose)


def test_zero_correction_reproduces_constant_velocity_exactly():
    commands = np.random.default_rng(2).uniform(-1, 1, (4, 10, 3)).astype(np.float32)
    pose = residual_poses(jnp.asarray(commands), jnp.zeros_like(commands))
    const_pose, const_prob = ConstantVelocityModel().predict({"commands": commands})
    np.testing.assert_array_equal(np.asarray(pose), const_pose)
    assert not const_prob.any()


def test_known_correction_drives_a_square():
    # Command 1 m/s ahead, corrected by a yaw rate of pi rad/s: each 0.5 s step moves 0.5 m, then turns 90 deg.
    commands = jnp.tile(jnp.array([1.0, 0.0, 0.0]), (4, 1))
    corrections = jnp.tile(jnp.array([0.0, 0.0, jnp.pi]), (4, 1))
    pose = np.asarray(residual_poses(commands, corrections, dt=0.5))
    np.testing.assert_allclose(pose[:, :2], [[0.5, 0.0], [0.5, 0.5], [0.0, 0.5], [0.0, 0.0]], atol=1e-6)
    yaw = np.arctan2(pose[:, 2], pose[:, 3])
    np.testing.assert_allclose(np.cos(yaw - np.pi / 2 * np.arange(1, 5)), 1.0, atol=1e-6)


def test_lateral_velocity_moves_sideways_in_the_start_frame():
    pose = np.asarray(integrate_velocities(jnp.array([[0.0, 0.4, 0.0], [0.2, 0.0, 0.0]]), dt=0.5))
    np.testing.assert_allclose(pose[:, :2], [[0.0, 0.2], [0.1, 0.2]], atol=1e-7)


def constructed_targets():
    """Two windows, 3 steps: the second fails from step 1 on (pose frozen at (1, 0))."""
    pose = np.zeros((2, 3, 4), np.float32)
    pose[..., 3] = 1.0
    pose[0, :, 0] = [0.5, 1.0, 1.5]
    pose[1, :, 0] = [0.5, 1.0, 1.0]
    failure = np.array([[False, False, False], [False, True, True]])
    return pose, failure


def outputs_for(pose, logit):
    return FDMOutputs(jnp.zeros(pose.shape[:-1] + (3,)), jnp.asarray(logit), jnp.asarray(pose))


def test_loss_of_perfect_poses_has_no_pose_or_stop_terms():
    pose, failure = constructed_targets()
    logit = np.where(failure, 20.0, -20.0)
    loss, terms = fdm_loss(outputs_for(pose, logit), pose, failure, FDMLossConfig())
    assert terms["position"] == 0 and terms["heading"] == 0 and terms["stop"] == 0
    assert terms["failure"] < 1e-6
    assert loss < 1e-5


def test_stop_loss_counts_only_failed_steps():
    pose, failure = constructed_targets()
    logit = np.zeros_like(failure, np.float32)
    # An error of 1 m in x on a step that did not fail: pose loss, no stop loss.
    wrong_free = pose.copy()
    wrong_free[0, 2, 0] += 1.0
    _, terms = fdm_loss(outputs_for(wrong_free, logit), pose, failure, FDMLossConfig())
    assert terms["stop"] == 0
    # Sum over the 3 steps of the per-step MSE over (window, x/y): 1 / (2 windows * 2 dims).
    np.testing.assert_allclose(terms["position"], 0.25, rtol=1e-6)
    # The robot kept walking after it failed (no stop): both terms. The stop term is the pose MSE over the 2
    # failed steps and 4 pose components: (0.5^2) / 4 / 2.
    walked_on = pose.copy()
    walked_on[1, 2, 0] = 1.5
    _, terms = fdm_loss(outputs_for(walked_on, logit), pose, failure, FDMLossConfig())
    np.testing.assert_allclose(terms["stop"], 0.25 / 4 / 2, rtol=1e-6)
    np.testing.assert_allclose(terms["failure"], np.log(2.0), rtol=1e-6)


def test_loss_weights_combine_the_terms():
    pose, failure = constructed_targets()
    rng = np.random.default_rng(3)
    outputs = outputs_for(pose + rng.normal(size=pose.shape).astype(np.float32), rng.normal(size=failure.shape))
    cfg = FDMLossConfig()
    loss, terms = fdm_loss(outputs, pose, failure, cfg)
    expected = 2.0 * terms["failure"] + 1.7 * terms["position"] + 1.7 * terms["heading"] + 1.0 * terms["stop"]
    np.testing.assert_allclose(loss, expected, rtol=1e-6)


def test_padded_rows_do_not_change_the_loss():
    pose, failure = constructed_targets()
    rng = np.random.default_rng(4)
    outputs = outputs_for(pose + rng.normal(size=pose.shape).astype(np.float32), rng.normal(size=failure.shape))
    loss, _ = fdm_loss(outputs, pose, failure, FDMLossConfig())
    padded = FDMOutputs(*(jnp.concatenate([x, 7 * jnp.ones_like(x[:1])]) for x in outputs))
    pad_pose = np.concatenate([pose, np.zeros_like(pose[:1])])
    pad_failure = np.concatenate([failure, np.ones_like(failure[:1])])
    padded_loss, _ = fdm_loss(padded, pad_pose, pad_failure, FDMLossConfig(), jnp.array([1.0, 1.0, 0.0]))
    np.testing.assert_allclose(padded_loss, loss, rtol=1e-6)


def test_synthetic_half_command_targets_follow_half_the_command():
    ds = half_command_windows(8, seed=0)
    w = ds[np.arange(8)]
    np.testing.assert_allclose(w["future_pose"], integrate_velocities(0.5 * w["commands"]), atol=1e-6)


def test_synthetic_wall_labels_are_frozen_after_failure_and_follow_the_wall():
    ds = wall_windows(256, seed=0)
    w = ds[np.arange(256)]
    failing = w["future_failure"]
    assert 0.2 < failing.any(axis=1).mean() < 0.8
    assert np.all(np.diff(failing.astype(int), axis=1) >= 0)  # once failed, failed
    for i in np.flatnonzero(failing.any(axis=1)):
        first = np.argmax(failing[i])
        np.testing.assert_array_equal(w["future_pose"][i, first:], np.repeat(w["future_pose"][i, first:first + 1], 10 - first, 0))
    walls = (w["height_scan"] == 1.5).any(axis=(1, 2))
    assert not failing[~walls].any()  # nothing fails without a wall


def test_max_pool_equals_flax_max_pool():
    import flax.linen as nn

    from fdm_jax.models.fdm import max_pool_same

    x = jax.random.normal(jax.random.key(0), (2, 54, 40, 3))
    expected = nn.max_pool(x, (3, 3), strides=(2, 2), padding=((1, 1), (1, 1)))
    np.testing.assert_array_equal(max_pool_same(x), expected)


@pytest.mark.parametrize("stride,channels", [(1, 1), (2, 3)])
def test_matmul_convolution_and_its_gradients_equal_xla_convolution(stride, channels):
    """The CNN's hand-written convolution (matmul forward, custom gradients) against lax's own."""
    from fdm_jax.models.fdm import conv_valid

    kx, kk, kg = jax.random.split(jax.random.key(0), 3)
    x = jax.random.normal(kx, (2, 13, 11, channels))
    kernel = jax.random.normal(kk, (3, 3, channels, 4))

    def reference(x, kernel):
        return jax.lax.conv_general_dilated(x, kernel, (stride, stride), "VALID",
                                            dimension_numbers=("NHWC", "HWIO", "NHWC"))

    np.testing.assert_allclose(conv_valid(x, kernel, stride), reference(x, kernel), rtol=1e-5, atol=1e-5)
    probe = jax.random.normal(kg, reference(x, kernel).shape)
    ours = jax.grad(lambda a, b: jnp.sum(conv_valid(a, b, stride) * probe), argnums=(0, 1))(x, kernel)
    theirs = jax.grad(lambda a, b: jnp.sum(reference(a, b) * probe), argnums=(0, 1))(x, kernel)
    for got, want in zip(ours, theirs):
        np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-4)


def test_cnn_equals_the_plain_layer_order_at_any_block_size():
    """Blocked, pool-before-activation CNN against conv -> leaky ReLU -> max-pool over the whole batch
    (the paper's order, XLA's convolution), values and parameter gradients, with a padded last block."""
    import flax.linen as nn

    from fdm_jax.models.fdm import HeightScanCNN

    scans = jax.random.normal(jax.random.key(0), (37, 60, 46))
    cnn = HeightScanCNN((32, 64, 128, 256), 7, 0.01, chunk=8)
    variables = cnn.init(jax.random.key(1), scans)

    def reference(variables, scans):
        x = scans[..., None]
        for i in range(4):
            layer = variables["params"][f"Conv_{i}"]
            x = jax.lax.conv_general_dilated(x, layer["kernel"], (1, 1) if i == 0 else (2, 2), "VALID",
                                             dimension_numbers=("NHWC", "HWIO", "NHWC"))
            x = nn.leaky_relu(x + layer["bias"], 0.01)
            if i == 0:
                x = nn.max_pool(x, (3, 3), strides=(2, 2), padding=((1, 1), (1, 1)))
        return x.reshape(x.shape[0], -1)

    np.testing.assert_allclose(cnn.apply(variables, scans), reference(variables, scans), rtol=1e-4, atol=1e-5)
    probe = jax.random.normal(jax.random.key(2), (37, 512))
    ours = jax.grad(lambda v: jnp.sum(cnn.apply(v, scans) * probe))(variables)
    theirs = jax.grad(lambda v: jnp.sum(reference(v, scans) * probe))(variables)
    for got, want in zip(jax.tree_util.tree_leaves(ours), jax.tree_util.tree_leaves(theirs)):
        np.testing.assert_allclose(got, want, rtol=1e-3, atol=1e-4)
