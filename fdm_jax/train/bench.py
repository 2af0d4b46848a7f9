"""`python -m fdm_jax bench train`: FDM training throughput at batch 2048 against this machine's own matmul rate.

The model's FLOPs per step are the matrix-multiply FLOPs of the forward + backward pass, counted on its
jaxpr (`matmul_flops`; the augmentation and optimiser update are excluded: they are not model FLOPs); the
achieved rate is those FLOPs times the measured steps per second of the full train step (augmentation,
loss, grads, Adam). XLA's own cost analysis is no use here: it counts a while loop's body once, so the
two GRUs' ten steps each would count as one. The step's parts (augmentation, forward, forward + backward,
the height-scan CNN's forward + backward) are timed on their own as well, to show where the time goes.
"""

import resource
import time

import jax
from jax.extend import core as jax_core
import jax.numpy as jnp
import numpy as np

from fdm_jax.io import write_json_atomic
from fdm_jax.models.fdm import FDMConfig
from fdm_jax.train.augment import AugmentConfig
from fdm_jax.train.families import get_family
from fdm_jax.train.losses import FDMLossConfig
from fdm_jax.train.optim import OptimConfig, make_optimizer, make_plateau
from fdm_jax.train.synthetic import half_command_windows
from fdm_jax.train.trainer import LABEL_FIELDS, initial_state, make_train_step

BATCH = 2048
MATMUL_SIZE = 2048


def _median_seconds(call, repeats: int) -> float:
    """Median wall time of call() (no arguments; returns arrays to wait for) after a compiling warm-up call:
    the median, because this shared machine's speed drifts by +-10 % between calls."""
    jax.block_until_ready(call())
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        jax.block_until_ready(call())
        times.append(time.perf_counter() - start)
    return float(np.median(times))


def matmul_gflops(size: int = MATMUL_SIZE, repeats: int = 7) -> float:
    """float32 [size, size] @ [size, size] GFLOP/s of this machine (through XLA, like the model)."""
    a = jax.random.normal(jax.random.key(0), (size, size), jnp.float32)
    b = jax.random.normal(jax.random.key(1), (size, size), jnp.float32)
    matmul = jax.jit(jnp.matmul)
    seconds = _median_seconds(lambda: matmul(a, b), repeats)
    return 2.0 * size**3 / seconds / 1e9


def _dot_flops(eqn) -> float:
    (lhs_contract, _), _ = eqn.params["dimension_numbers"]
    lhs = eqn.invars[0].aval.shape
    out = eqn.outvars[0].aval.shape
    return 2.0 * np.prod(out, dtype=float) * np.prod([lhs[d] for d in lhs_contract], dtype=float)


def _conv_flops(eqn) -> float:
    rhs = eqn.invars[1].aval.shape  # kernel; its input-feature dim is already divided by the group count
    out = eqn.outvars[0].aval.shape
    spec = eqn.params["dimension_numbers"].rhs_spec  # (out feature, in feature, spatial...)
    per_output = np.prod([rhs[d] for d in spec[1:]], dtype=float)
    return 2.0 * np.prod(out, dtype=float) * per_output


def matmul_flops(jaxpr) -> float:
    """Multiply-add FLOPs (2 per MAC) of every dot_general and convolution in a (closed) jaxpr, with scan
    bodies counted once per step and other sub-jaxprs (pjit, custom_vjp/jvp, remat, cond branches at
    their largest) once."""
    jaxpr = getattr(jaxpr, "jaxpr", jaxpr)
    total = 0.0
    for eqn in jaxpr.eqns:
        name = eqn.primitive.name
        if name == "dot_general":
            total += _dot_flops(eqn)
        elif name == "conv_general_dilated":
            total += _conv_flops(eqn)
        elif name == "scan":
            total += eqn.params["length"] * matmul_flops(eqn.params["jaxpr"])
        elif name == "cond":
            total += max(matmul_flops(branch) for branch in eqn.params["branches"])
        else:
            total += sum(matmul_flops(sub) for sub in jax_core.jaxprs_in_params(eqn.params))
    return total


def _loss_fn(family, module, variables, normalizer, windows):
    """loss(params, key) of one batch of raw windows (no augmentation), as the train step computes it."""

    def loss(params, key):
        inputs = family.normalize(windows, normalizer)
        outputs, _ = family.apply_train(module, {**variables, "params": params}, inputs, key)
        return family.loss(outputs, windows["future_pose"], windows["future_failure"], FDMLossConfig())[0]

    return loss


def _model_flops_per_step(family, module, variables, normalizer, windows) -> float:
    """Matmul FLOPs of forward + backward of the loss for one batch, counted on the model with its CNN in
    one block: the blocked CNN's forward recomputed in the backward pass is work of the implementation,
    not FLOPs of the model."""
    unblocked = module.clone(cnn_chunk=windows["height_scan"].shape[0])
    loss = _loss_fn(family, unblocked, variables, normalizer, windows)
    return matmul_flops(jax.make_jaxpr(jax.grad(loss))(variables["params"], jax.random.key(0)))


def _seconds_by_part(family, module, variables, normalizer, windows, augment: AugmentConfig | None) -> dict:
    """Median seconds of the train step's parts at this batch, each jitted on its own: where the time goes."""
    key = jax.random.key(2)
    params = variables["params"]
    loss = _loss_fn(family, module, variables, normalizer, windows)

    def cnn_loss(params):
        scans = windows["height_scan"]
        encoding = module.apply({**variables, "params": params}, scans, method=lambda fdm, s: fdm.scan_encoder(s))
        return jnp.sum(jnp.square(encoding))

    forward, forward_backward, cnn = jax.jit(loss), jax.jit(jax.grad(loss)), jax.jit(jax.grad(cnn_loss))
    parts = {
        "forward": _median_seconds(lambda: forward(params, key), 3),
        "forward_backward": _median_seconds(lambda: forward_backward(params, key), 3),
        "cnn_forward_backward": _median_seconds(lambda: cnn(params), 3),
    }
    if augment is not None:
        augment_batch = jax.jit(lambda k: family.augment(k, windows, augment))
        parts["augment"] = _median_seconds(lambda: augment_batch(key), 3)
    return parts


def bench_train(json_path=None, steps: int = 8, augment: bool = True, batch: int = BATCH) -> dict:
    """Measures FDM training at `batch` (2048, the paper's) on synthetic windows (median of `steps` steps).

    Returns:
      {"train": {"samples_per_s", "peak_rss_mb", "model_gflops" (achieved GFLOP/s of the model's forward and
      backward), "matmul_gflops" (this machine, same run), "ratio", "flops_per_sample", "batch",
      "augmentation", "device", "seconds": {"step", "augment", "forward", "forward_backward",
      "cnn_forward_backward" (the height-scan CNN's share of it)}}}.
    """
    family = get_family("fdm")
    data = half_command_windows(batch, seed=0)
    raw = data[np.arange(batch)]
    windows = {name: jnp.asarray(raw[name]) for name in family.input_fields + LABEL_FIELDS}
    shapes = {name: raw[name].shape[1:] for name in family.input_fields}
    module = family.build(FDMConfig(), shapes)
    optim = OptimConfig()
    optimizer, plateau = make_optimizer(optim), make_plateau(optim)
    state = initial_state(family, module, windows, optimizer, plateau, jax.random.key(0))
    normalizer = family.fit_normalizer(data, np.arange(batch))
    augment_config = AugmentConfig() if augment else None
    step = make_train_step(family, module, FDMLossConfig(), optimizer, augment_config)
    flops = _model_flops_per_step(family, module, state.variables, normalizer, windows)

    key = jax.random.key(1)
    current = {"state": state}  # the step donates its input state, so each call feeds the last one's

    def train_step():
        current["state"], _ = step(current["state"], normalizer, windows, key)
        return current["state"]

    seconds = _median_seconds(train_step, steps)
    model_gflops = flops / seconds / 1e9
    peak_rss_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # before the parts' own programs
    parts = _seconds_by_part(family, module, current["state"].variables, normalizer, windows, augment_config)
    machine = matmul_gflops()
    result = {
        "train": {
            "samples_per_s": batch / seconds,
            "peak_rss_mb": peak_rss_mb,
            "model_gflops": model_gflops,
            "matmul_gflops": machine,
            "ratio": model_gflops / machine,
            "flops_per_sample": flops / batch,
            "batch": batch,
            "augmentation": augment,
            "device": jax.devices()[0].device_kind,
            "seconds": {"step": seconds, **parts},
        }
    }
    if json_path is not None:
        write_json_atomic(json_path, result)
    return result
