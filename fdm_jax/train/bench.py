"""`python -m fdm_jax bench train`: FDM training throughput at batch 2048 against this machine's own matmul rate.

The model's FLOPs per step are the matrix-multiply FLOPs of the forward + backward pass, counted on its
jaxpr (`matmul_flops`; the augmentation and optimiser update are excluded: they are not model FLOPs); the
achieved rate is those FLOPs times the measured steps per second of the full train step (augmentation,
loss, grads, Adam). XLA's own cost analysis is no use here: it counts a while loop's body once, so the
two GRUs' ten steps each would count as one. The step's parts (augmentation, forward, forward + backward,
the height-scan CNN's forward + backward) are timed on their own as well, to show where the time goes.
"""

import resource

import jax
import jax.numpy as jnp
import numpy as np

from fdm_jax import parallel
from fdm_jax.io import write_json_atomic
from fdm_jax.models.fdm import FDMConfig
from fdm_jax.perf import matmul_flops, matmul_gflops, median_seconds
from fdm_jax.train.augment import AugmentConfig
from fdm_jax.train.families import get_training_family
from fdm_jax.train.losses import FDMLossConfig
from fdm_jax.train.optim import OptimConfig, make_optimizer, make_plateau
from fdm_jax.train.synthetic import half_command_windows
from fdm_jax.train.trainer import LABEL_FIELDS, initial_state, make_train_step

BATCH = 2048


def _loss_fn(family, module, variables, normalizer, windows):
    """loss(params, key) of one batch of raw windows (no augmentation), as the train step computes it."""

    def loss(params, key):
        inputs = family.model.normalize(windows, normalizer)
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
        "forward": median_seconds(lambda: forward(params, key), 3),
        "forward_backward": median_seconds(lambda: forward_backward(params, key), 3),
        "cnn_forward_backward": median_seconds(lambda: cnn(params), 3),
    }
    if augment is not None:
        augment_batch = jax.jit(lambda k: family.augment(k, windows, augment))
        parts["augment"] = median_seconds(lambda: augment_batch(key), 3)
    return parts


def _device_scaling(step, state, normalizer, windows: dict, key, steps: int, devices: int) -> list[dict]:
    """samples/s of the train step with the batch split over 1, 2, ... `devices` devices (`fdm_jax.parallel`),
    each with its speedup over one device of the same measurement."""
    batch = len(windows["commands"])
    rows = []
    for count in parallel.device_counts(devices):
        mesh = parallel.device_mesh(count)
        parallel.check_divisible(batch, mesh, "the bench's batch")
        current = {"state": parallel.replicate(state, mesh)}
        placed, stats = parallel.global_batch(windows, mesh, batch), parallel.replicate(normalizer, mesh)

        def train_step():
            current["state"], _ = step(current["state"], stats, placed, key)
            return current["state"]

        rows.append({"devices": count, "samples_per_s": batch / median_seconds(train_step, steps)})
    return [{**row, "speedup": row["samples_per_s"] / rows[0]["samples_per_s"]} for row in rows]


def bench_train(json_path=None, steps: int = 8, augment: bool = True, batch: int = BATCH, devices: int = 1) -> dict:
    """Measures FDM training at `batch` (2048, the paper's) on synthetic windows (median of `steps` steps);
    with devices > 1 also the batch split over 1 to `devices` devices (`_device_scaling`).

    Returns:
      {"train": {"samples_per_s", "peak_rss_mb", "model_gflops" (achieved GFLOP/s of the model's forward and
      backward), "matmul_gflops" (this machine, same run), "ratio", "flops_per_sample", "batch",
      "augmentation", "device", "seconds": {"step", "augment", "forward", "forward_backward",
      "cnn_forward_backward" (the height-scan CNN's share of it)}, "devices": [{"devices", "samples_per_s",
      "speedup"}] where devices > 1}}.
    """
    family = get_training_family("fdm")
    data = half_command_windows(batch, seed=0)
    raw = data[np.arange(batch)]
    windows = {name: jnp.asarray(raw[name]) for name in family.model.input_fields + LABEL_FIELDS}
    shapes = {name: raw[name].shape[1:] for name in family.model.input_fields}
    module = family.model.build(FDMConfig(), shapes)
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

    seconds = median_seconds(train_step, steps)
    model_gflops = flops / seconds / 1e9
    peak_rss_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # before the parts' own programs
    scaling = (_device_scaling(step, current["state"], normalizer, windows, key, steps, devices)
               if devices > 1 else None)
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
            **({"devices": scaling} if scaling else {}),
        }
    }
    if json_path is not None:
        write_json_atomic(json_path, result)
    return result
