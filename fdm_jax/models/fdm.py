"""The perceptive forward dynamics model (paper, Detailed Model Structure) as a Flax linen module.

History GRU (states + proprioception) and height-scan CNN form an observation encoding; a forecast GRU reads,
at every prediction step, the command encoding joined to that observation encoding; two heads read all
forecast outputs: velocity corrections (integrated with the commands into poses) and failure logits.
`encode_observation` and `forecast` are separate methods so a planner encodes once and forecasts many
command sequences.

The GRUs follow PyTorch's gate layout (separate input and hidden biases), so the parameter count follows the
paper's listing: 1,076,364 for its 66 history inputs, 1,076,172 for ours (65: no contact flag, see
`fdm_jax.data.windows.history_features`). The authors' code also has an energy head (another
1280 -> 64 -> 10 MLP, 1.16 M in total); the paper's loss does not use energy, so it is not built here.
"""

import dataclasses
import functools
from typing import NamedTuple

import flax.linen as nn
import jax
import jax.numpy as jnp
from flax import struct

from fdm_jax.blocks import map_in_chunks
from fdm_jax.models.integrate import PREDICTION_DT_S, residual_poses

ABLATIONS = ("none", "no_state", "no_proprio", "no_height_scan")
ENERGY_CHANNEL = 4  # history_state channels: x, y, sin, cos, energy (no contact flag: data/windows.py).


INPUT_FIELDS = ("history_state", "history_proprio", "height_scan", "commands")


@dataclasses.dataclass(frozen=True)
class InputSpec:
    """Sizes of one window's inputs; they come from the platform (proprio_dim = 12 + 4 * joints)."""

    proprio_dim: int
    history_len: int = 10
    state_dim: int = 5
    scan_shape: tuple[int, int] = (60, 46)
    horizon: int = 10
    command_dim: int = 3

    @classmethod
    def from_shapes(cls, shapes: dict) -> "InputSpec":
        """From per-window field shapes, e.g. {"history_proprio": (10, 60), ...} (see INPUT_FIELDS)."""
        history_len, state_dim = shapes["history_state"]
        horizon, command_dim = shapes["commands"]
        return cls(
            proprio_dim=int(shapes["history_proprio"][-1]),
            history_len=int(history_len),
            state_dim=int(state_dim),
            scan_shape=tuple(int(s) for s in shapes["height_scan"]),
            horizon=int(horizon),
            command_dim=int(command_dim),
        )


def example_inputs(spec: InputSpec) -> dict:
    """One all-zero window of every input field ([1, ...], float32), e.g. for `FDM.init` or `jax.eval_shape`."""
    shapes = {
        "history_state": (spec.history_len, spec.state_dim),
        "history_proprio": (spec.history_len, spec.proprio_dim),
        "height_scan": tuple(spec.scan_shape),
        "commands": (spec.horizon, spec.command_dim),
    }
    return {name: jnp.zeros((1,) + shape, jnp.float32) for name, shape in shapes.items()}


@dataclasses.dataclass(frozen=True)
class FDMConfig:
    """Architecture of the FDM; defaults are the paper's listing (docs/reference.md, Model)."""

    history_hidden: int = 64
    history_layers: int = 2
    cnn_channels: tuple[int, ...] = (32, 64, 128, 256)
    cnn_first_kernel: int = 7
    action_features: int = 16
    bottleneck_features: tuple[int, ...] = (32, 4)
    forecast_hidden: int = 128
    forecast_layers: int = 2
    state_head_features: tuple[int, ...] = (128, 64)
    collision_head_features: tuple[int, ...] = (64,)
    dropout: float = 0.2
    leaky_slope: float = 0.01
    dt_s: float = PREDICTION_DT_S
    ablation: str = "none"

    def __post_init__(self):
        if self.ablation not in ABLATIONS:
            raise ValueError(f"unknown ablation {self.ablation!r}; choose one of {ABLATIONS}")


@struct.dataclass
class FDMNormalizer:
    """Input statistics from the training data, stored with the model.

    proprio_mean, proprio_std: [P] over all training windows and history steps.
    energy_min, energy_max: scalars of the raw energy channel (history_state[..., ENERGY_CHANNEL]).
    """

    proprio_mean: jnp.ndarray
    proprio_std: jnp.ndarray
    energy_min: jnp.ndarray
    energy_max: jnp.ndarray

    @classmethod
    def identity(cls, proprio_dim: int) -> "FDMNormalizer":
        """Statistics that leave proprio (up to the 0.01 guard) and energy in [0, 1] unchanged."""
        return cls(
            proprio_mean=jnp.zeros(proprio_dim),
            proprio_std=jnp.ones(proprio_dim) - 0.01,
            energy_min=jnp.zeros(()),
            energy_max=jnp.ones(()),
        )


PROPRIO_STD_GUARD = 0.01  # docs/reference.md: y = (x - mu) / (sigma + 0.01)
ENERGY_RANGE_GUARD = 1e-6  # a constant-energy training set must not divide by zero


def normalize_history(
    history_state: jnp.ndarray, history_proprio: jnp.ndarray, norm: FDMNormalizer
) -> tuple[jnp.ndarray, jnp.ndarray]:
    """Scales the history inputs with training statistics.

    Args:
      history_state: [N, H, 5] (x, y, sin, cos, raw energy).
      history_proprio: [N, H, P] raw proprioception.
      norm: training statistics.

    Returns:
      (history_state with energy min-max scaled [N, H, 6], standardised proprio [N, H, P]).
    """
    energy_range = jnp.maximum(norm.energy_max - norm.energy_min, ENERGY_RANGE_GUARD)
    energy = (history_state[..., ENERGY_CHANNEL] - norm.energy_min) / energy_range
    state = history_state.at[..., ENERGY_CHANNEL].set(energy)
    proprio = (history_proprio - norm.proprio_mean) / (norm.proprio_std + PROPRIO_STD_GUARD)
    return state, proprio


class FDMOutputs(NamedTuple):
    """corrections [..., T, 3] (dvx, dvy, dyaw rate); failure_logit [..., T]; pose [..., T, 4] base frame t0."""

    corrections: jnp.ndarray
    failure_logit: jnp.ndarray
    pose: jnp.ndarray


def _gru_cell(h: jnp.ndarray, gates_i: jnp.ndarray, gates_h: jnp.ndarray) -> jnp.ndarray:
    """One GRU update (PyTorch gate order r, z, n): h [N, h], gates_i = x W_i + b_i and gates_h = h W_h + b_h
    [N, 3h] -> new h [N, h]."""
    hidden = h.shape[-1]
    r = jax.nn.sigmoid(gates_i[:, :hidden] + gates_h[:, :hidden])
    z = jax.nn.sigmoid(gates_i[:, hidden : 2 * hidden] + gates_h[:, hidden : 2 * hidden])
    n = jnp.tanh(gates_i[:, 2 * hidden :] + r * gates_h[:, 2 * hidden :])
    return (1.0 - z) * n + z * h


class DenseParams(nn.Module):
    """The kernel [in, features] and bias [features] (or None) of an `nn.Dense` with the same name, shapes and
    initialisers, as plain arrays for use inside `lax.scan`."""

    features: int
    use_bias: bool = True

    @nn.compact
    def __call__(self, in_features: int) -> tuple[jnp.ndarray, jnp.ndarray | None]:
        kernel = self.param("kernel", nn.initializers.lecun_normal(), (in_features, self.features))
        bias = self.param("bias", nn.initializers.zeros_init(), (self.features,)) if self.use_bias else None
        return kernel, bias


class GRU(nn.Module):
    """Stacked GRU with dropout between layers (PyTorch semantics), unrolled with one lax.scan over time.

    The first layer's input may be split into a per-step part and a static part repeated at every step;
    the static part is projected once instead of T times (the same weights as one projection of the
    concatenation, so the parameter count is unchanged).

    Every layer advances inside the same scan step and projects its input there: on XLA:CPU a scan over
    precomputed [T, N, 3h] input gates fuses the per-step slice into the gate arithmetic, which measured
    about 3x slower than these small in-loop matmuls (2048 x 10 steps, hidden 128).
    """

    hidden: int
    layers: int
    dropout: float

    @nn.compact
    def __call__(self, inputs: jnp.ndarray, static: jnp.ndarray | None = None, *, train: bool = False):
        """inputs [N, T, in]; static [N, S] or [1, S] (shared by all N); returns outputs [N, T, hidden]."""
        n, steps, _ = inputs.shape
        gates = 3 * self.hidden
        kernel_in0, bias_in0 = DenseParams(gates, name="layer0_input")(inputs.shape[-1])
        static_gates = bias_in0
        if static is not None:
            kernel_static, _ = DenseParams(gates, use_bias=False, name="layer0_static")(static.shape[-1])
            static_gates = static @ kernel_static + bias_in0
        inputs_params = [DenseParams(gates, name=f"layer{layer}_input")(self.hidden) for layer in range(1, self.layers)]
        hidden_params = [
            (
                self.param(f"layer{layer}_kernel_h", nn.initializers.orthogonal(), (self.hidden, gates)),
                self.param(f"layer{layer}_bias_h", nn.initializers.zeros, (gates,)),
            )
            for layer in range(self.layers)
        ]
        # Dropout on every layer's input but the first, drawn for all steps at once: [layers - 1, T, N, h].
        keep = None
        if train and self.dropout > 0 and self.layers > 1:
            ones = jnp.ones((self.layers - 1, steps, n, self.hidden), inputs.dtype)
            keep = jnp.swapaxes(nn.Dropout(self.dropout, deterministic=False)(ones), 0, 1)

        def step(hs, per_step):
            x, keep_t = per_step
            new = []
            for layer, (h, (kernel_h, bias_h)) in enumerate(zip(hs, hidden_params)):
                if layer == 0:
                    gates_i = x @ kernel_in0 + static_gates
                else:
                    below = new[-1] if keep_t is None else new[-1] * keep_t[layer - 1]
                    kernel_i, bias_i = inputs_params[layer - 1]
                    gates_i = below @ kernel_i + bias_i
                new.append(_gru_cell(h, gates_i, h @ kernel_h + bias_h))
            return tuple(new), new[-1]

        h0 = tuple(jnp.zeros((n, self.hidden), inputs.dtype) for _ in range(self.layers))
        _, outputs = jax.lax.scan(step, h0, (jnp.swapaxes(inputs, 0, 1), keep))
        return jnp.swapaxes(outputs, 0, 1)


def _max_pool_axis(x: jnp.ndarray, axis: int, window: int, stride: int) -> jnp.ndarray:
    pad = (window - 1) // 2
    out = (x.shape[axis] + 2 * pad - window) // stride + 1
    widths = [(0, 0)] * x.ndim
    widths[axis] = (pad, pad)
    padded = jnp.pad(x, widths, constant_values=-jnp.inf)
    taps = [jax.lax.slice_in_dim(padded, i, i + stride * (out - 1) + 1, stride, axis) for i in range(window)]
    return functools.reduce(jnp.maximum, taps)


def max_pool_same(x: jnp.ndarray, window: int = 3, stride: int = 2) -> jnp.ndarray:
    """Max-pool [N, H, W, C] with padding (window - 1) // 2 of -inf on each side (PyTorch MaxPool2d padding=1).

    Pooled along H, then along W (max is separable), each as a maximum over strided slices: its gradient is
    a few selects and pads, where XLA:CPU's select-and-scatter (the gradient of `nn.max_pool`) and the
    9-slice 2D form were measured about 4x and 2x slower on the 54 x 40 x 32 activations.
    """
    return _max_pool_axis(_max_pool_axis(x, 1, window, stride), 2, window, stride)


def _out_size(size: int, kernel: int, stride: int) -> int:
    return (size - kernel) // stride + 1


def _patches(x: jnp.ndarray, size: tuple[int, int], stride: int) -> jnp.ndarray:
    """[N, H, W, C] -> [N * Ho * Wo, kh * kw * C], taps in the kernel's (row, col, channel) order."""
    kh, kw = size
    ho, wo = _out_size(x.shape[1], kh, stride), _out_size(x.shape[2], kw, stride)
    taps = [
        x[:, i : i + stride * (ho - 1) + 1 : stride, j : j + stride * (wo - 1) + 1 : stride, :]
        for i in range(kh)
        for j in range(kw)
    ]
    return jnp.concatenate(taps, axis=-1).reshape(-1, kh * kw * x.shape[-1])


def _conv_valid_fwd(x, kernel, stride):
    kh, kw, _, features = kernel.shape
    patches = _patches(x, (kh, kw), stride)
    out_shape = (x.shape[0], _out_size(x.shape[1], kh, stride), _out_size(x.shape[2], kw, stride), features)
    return (patches @ kernel.reshape(-1, features)).reshape(out_shape), (patches, x, kernel)


@functools.partial(jax.custom_vjp, nondiff_argnums=(2,))
def conv_valid(x: jnp.ndarray, kernel: jnp.ndarray, stride: int) -> jnp.ndarray:
    """Unpadded strided convolution x [N, H, W, C] * kernel [kh, kw, C, O] -> [N, Ho, Wo, O], as matmuls.

    Forward: patches [N Ho Wo, kh kw C] @ kernel [kh kw C, O]. Gradients: patches^T @ grad for the kernel,
    grad @ kernel^T scattered back to the taps for the input. XLA:CPU's own convolution gradients (kernel
    gradients as convolutions with batch and feature swapped, strided input gradients as convolutions of a
    dilated gradient) measured 2-3x slower in total on the height-scan CNN at batch 2048; the patches are
    built once and kept for the backward pass. Where the input gradient is unused (the first layer reads
    data), XLA drops it.
    """
    return _conv_valid_fwd(x, kernel, stride)[0]


def _conv_valid_bwd(stride, residuals, grad):
    patches, x, kernel = residuals
    kh, kw, channels, features = kernel.shape
    _, height, width, _ = x.shape
    out_hw = grad.shape[1:3]
    grad_rows = grad.reshape(-1, features)
    grad_kernel = (patches.T @ grad_rows).reshape(kernel.shape)
    grad_patches = (grad_rows @ kernel.reshape(-1, features).T).reshape(grad.shape[:3] + (kh * kw, channels))
    grad_x = jnp.zeros_like(x)
    for tap in range(kh * kw):
        i, j = divmod(tap, kw)
        # Each tap's gradient lands on a strided sub-grid of the input: interior padding spreads it there.
        widths = [
            (0, 0, 0),
            (i, height - i - stride * (out_hw[0] - 1) - 1, stride - 1),
            (j, width - j - stride * (out_hw[1] - 1) - 1, stride - 1),
            (0, 0, 0),
        ]
        grad_x = grad_x + jax.lax.pad(grad_patches[:, :, :, tap], jnp.zeros((), x.dtype), widths)
    return grad_x, grad_kernel


conv_valid.defvjp(_conv_valid_fwd, _conv_valid_bwd)


class ConvParams(nn.Module):
    """The kernel [k, k, in, features] and bias [features] of an unpadded square convolution, with
    `nn.Conv`'s initialisers, as plain arrays for use inside `lax.map`."""

    features: int
    kernel_size: int

    @nn.compact
    def __call__(self, in_features: int) -> tuple[jnp.ndarray, jnp.ndarray]:
        shape = (self.kernel_size, self.kernel_size, in_features, self.features)
        kernel = self.param("kernel", nn.initializers.lecun_normal(), shape)
        bias = self.param("bias", nn.initializers.zeros_init(), (self.features,))
        return kernel, bias


# Rows of height scans per CNN block. The first layer's [rows, 54, 40, 32] activations and their 49-tap patch
# matrix then stay in the core's cache through the bias, leaky ReLU, pool and their gradients instead of
# streaming 0.5-0.9 GB each through memory at batch 2048: 2x faster forward and backward (32 measured
# best of 16-256), the forward recomputed in the backward pass costing less than storing it.
CNN_CHUNK = 32


class HeightScanCNN(nn.Module):
    """4 unpadded convolutions with leaky ReLUs and a max-pool after the first; [N, 60, 46] -> [N, 512],
    computed in blocks of `chunk` scans (the result does not depend on it)."""

    channels: tuple[int, ...]
    first_kernel: int
    leaky_slope: float
    chunk: int = CNN_CHUNK

    @nn.compact
    def __call__(self, height_scan: jnp.ndarray) -> jnp.ndarray:
        in_channels = (1,) + self.channels[:-1]
        kernels = (self.first_kernel,) + (3,) * (len(self.channels) - 1)
        layers = [
            ConvParams(out, kernel, name=f"Conv_{i}")(inp)
            for i, (out, inp, kernel) in enumerate(zip(self.channels, in_channels, kernels))
        ]

        def encode(scans):
            x = scans[..., None]
            for i, (kernel, bias) in enumerate(layers):
                x = conv_valid(x, kernel, 1 if i == 0 else 2)
                if i == 0:
                    # Pooling first is exact (bias and leaky ReLU are increasing, so they commute with max)
                    # and leaves them a quarter of the activations: 17 % off the CNN's forward + backward.
                    x = max_pool_same(x)
                x = nn.leaky_relu(x + bias, self.leaky_slope)
            return x.reshape(x.shape[0], -1)

        return map_in_chunks(encode, height_scan, self.chunk)


class MLP(nn.Module):
    """Dense layers with leaky ReLU between them; optional dropout after the last hidden layer."""

    features: tuple[int, ...]
    leaky_slope: float
    dropout_before_output: float = 0.0

    @nn.compact
    def __call__(self, x: jnp.ndarray, *, train: bool = False) -> jnp.ndarray:
        for features in self.features[:-1]:
            x = nn.leaky_relu(nn.Dense(features)(x), self.leaky_slope)
        if self.dropout_before_output:
            x = nn.Dropout(self.dropout_before_output, deterministic=not train)(x)
        return nn.Dense(self.features[-1])(x)


class FDM(nn.Module):
    """Perceptive forward dynamics model. Inputs are normalised with `normalize_history` first.

    cnn_chunk: height scans per CNN block (`CNN_CHUNK`); an execution setting, not part of the model.
    """

    config: FDMConfig
    spec: InputSpec
    cnn_chunk: int = CNN_CHUNK

    def setup(self):
        cfg = self.config
        self.history_encoder = GRU(cfg.history_hidden, cfg.history_layers, cfg.dropout)
        self.bottleneck = MLP(cfg.bottleneck_features, cfg.leaky_slope)
        if cfg.ablation != "no_height_scan":
            self.scan_encoder = HeightScanCNN(cfg.cnn_channels, cfg.cnn_first_kernel, cfg.leaky_slope, self.cnn_chunk)
        self.action_encoder = nn.Dense(cfg.action_features)
        self.action_dropout = nn.Dropout(cfg.dropout)
        self.forecaster = GRU(cfg.forecast_hidden, cfg.forecast_layers, cfg.dropout)
        self.state_head = MLP(
            cfg.state_head_features + (self.spec.horizon * 3,), cfg.leaky_slope, dropout_before_output=cfg.dropout
        )
        self.collision_head = MLP(cfg.collision_head_features + (self.spec.horizon,), cfg.leaky_slope)

    def encode_observation(
        self,
        history_state: jnp.ndarray,
        history_proprio: jnp.ndarray,
        height_scan: jnp.ndarray,
        *,
        train: bool = False,
    ) -> jnp.ndarray:
        """Encodes what the robot felt and sees.

        Args:
          history_state: [N, H, 6] normalised (see `normalize_history`), frame of the newest history pose.
          history_proprio: [N, H, P] normalised.
          height_scan: [N, 60, 46] robot-centred heights (no-hit = 1.5).

        Returns:
          observation encoding [N, E] (E = 64 + 512 + 4 for the full model).
        """
        parts = {"no_state": [history_proprio], "no_proprio": [history_state]}.get(
            self.config.ablation, [history_state, history_proprio]
        )
        history = self.history_encoder(jnp.concatenate(parts, axis=-1), train=train)[:, -1]
        encodings = [history, self.bottleneck(history)]
        if self.config.ablation != "no_height_scan":
            encodings.insert(1, self.scan_encoder(height_scan))
        return jnp.concatenate(encodings, axis=-1)

    def forecast(self, observation: jnp.ndarray, commands: jnp.ndarray, *, train: bool = False) -> FDMOutputs:
        """Predicts the outcome of command sequences from an observation encoding.

        Args:
          observation: [N, E] or [1, E] (broadcast over the command sequences) from `encode_observation`.
          commands: [N, T, 3] (vx, vy, yaw rate), base frame, each held `dt_s`.

        Returns:
          FDMOutputs with shapes [N, T, 3], [N, T], [N, T, 4].
        """
        actions = nn.leaky_relu(self.action_encoder(commands), self.config.leaky_slope)
        actions = self.action_dropout(actions, deterministic=not train)
        latents = self.forecaster(actions, observation, train=train)
        flat = latents.reshape(latents.shape[0], -1)
        corrections = self.state_head(flat, train=train).reshape(commands.shape)
        failure_logit = self.collision_head(flat)
        pose = residual_poses(commands, corrections, self.config.dt_s)
        return FDMOutputs(corrections, failure_logit, pose)

    def __call__(self, history_state, history_proprio, height_scan, commands, *, train: bool = False):
        """Both stages; arguments as in `encode_observation` and `forecast`."""
        observation = self.encode_observation(history_state, history_proprio, height_scan, train=train)
        return self.forecast(observation, commands, train=train)


def count_params(params) -> int:
    """Number of scalars in a parameter pytree."""
    return sum(int(p.size) for p in jax.tree_util.tree_leaves(params))
