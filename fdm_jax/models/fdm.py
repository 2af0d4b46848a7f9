"""The perceptive forward dynamics model (paper, Detailed Model Structure) as a Flax linen module.

History GRU (states + proprioception) and height-scan CNN form an observation encoding; a forecast GRU reads,
at every prediction step, the command encoding joined to that observation encoding; two heads read all
forecast outputs: velocity corrections (integrated with the commands into poses) and failure logits.
`encode_observation` and `forecast` are separate methods so a planner encodes once and forecasts many
command sequences.

The GRUs follow PyTorch's gate layout (separate input and hidden biases), so the parameter count equals the
paper's listing: 1,076,364 for the quadruped inputs. The authors' code also has an energy head (another
1280 -> 64 -> 10 MLP, 1.16 M in total); the paper's loss does not use energy, so it is not built here.
"""

import dataclasses
import functools
from typing import NamedTuple

import flax.linen as nn
import jax
import jax.numpy as jnp
from flax import struct

from fdm_jax.models.integrate import PREDICTION_DT_S, residual_poses

ABLATIONS = ("none", "no_past_state", "no_proprio", "no_height_scan")
ENERGY_CHANNEL = 5  # history_state channels: x, y, sin, cos, collision flag, energy.


INPUT_FIELDS = ("history_state", "history_proprio", "height_scan", "commands")


@dataclasses.dataclass(frozen=True)
class InputSpec:
    """Sizes of one window's inputs; they come from the platform (proprio_dim = 12 + 4 * joints)."""

    proprio_dim: int
    history_len: int = 10
    state_dim: int = 6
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
    """Architecture of the FDM; defaults are the paper's listing (REFERENCE.md, Model)."""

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
    energy_min, energy_max: scalars of the raw energy channel (history_state[..., 5]).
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


PROPRIO_STD_GUARD = 0.01  # REFERENCE.md: y = (x - mu) / (sigma + 0.01)
ENERGY_RANGE_GUARD = 1e-6  # a constant-energy training set must not divide by zero


def normalize_history(
    history_state: jnp.ndarray, history_proprio: jnp.ndarray, norm: FDMNormalizer
) -> tuple[jnp.ndarray, jnp.ndarray]:
    """Scales the history inputs with training statistics.

    Args:
      history_state: [N, H, 6] (x, y, sin, cos, collision flag, raw energy).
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


def _gru_scan(input_gates: jnp.ndarray, kernel_h: jnp.ndarray, bias_h: jnp.ndarray) -> jnp.ndarray:
    """Runs one GRU layer over time given its precomputed input projections.

    Args:
      input_gates: [N, T, 3h] x_t W_i + b_i for gates (r, z, n).
      kernel_h: [h, 3h]; bias_h: [3h].

    Returns:
      outputs [N, T, h], zero initial state.
    """
    hidden = kernel_h.shape[0]

    def step(h, gates_i):
        gates_h = h @ kernel_h + bias_h
        r = jax.nn.sigmoid(gates_i[:, :hidden] + gates_h[:, :hidden])
        z = jax.nn.sigmoid(gates_i[:, hidden : 2 * hidden] + gates_h[:, hidden : 2 * hidden])
        n = jnp.tanh(gates_i[:, 2 * hidden :] + r * gates_h[:, 2 * hidden :])
        h = (1.0 - z) * n + z * h
        return h, h

    h0 = jnp.zeros(input_gates.shape[:1] + (hidden,), input_gates.dtype)
    _, outputs = jax.lax.scan(step, h0, jnp.swapaxes(input_gates, 0, 1))
    return jnp.swapaxes(outputs, 0, 1)


class GRU(nn.Module):
    """Stacked GRU with dropout between layers (PyTorch semantics), unrolled with lax.scan.

    The first layer's input may be split into a per-step part and a static part repeated at every step;
    the static part is projected once instead of T times (the same weights as one projection of the
    concatenation, so the parameter count is unchanged).
    """

    hidden: int
    layers: int
    dropout: float

    @nn.compact
    def __call__(self, inputs: jnp.ndarray, static: jnp.ndarray | None = None, *, train: bool = False):
        """inputs [N, T, in]; static [N, S] or [1, S] (shared by all N); returns outputs [N, T, hidden]."""
        gates = nn.Dense(3 * self.hidden, name="layer0_input")(inputs)
        if static is not None:
            static_gates = nn.Dense(3 * self.hidden, use_bias=False, name="layer0_static")(static)
            gates = gates + static_gates[:, None, :]
        outputs = None
        for layer in range(self.layers):
            if layer > 0:
                dropped = nn.Dropout(self.dropout, deterministic=not train)(outputs)
                gates = nn.Dense(3 * self.hidden, name=f"layer{layer}_input")(dropped)
            kernel_h = self.param(f"layer{layer}_kernel_h", nn.initializers.orthogonal(), (self.hidden, 3 * self.hidden))
            bias_h = self.param(f"layer{layer}_bias_h", nn.initializers.zeros, (3 * self.hidden,))
            outputs = _gru_scan(gates, kernel_h, bias_h)
        return outputs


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


class HeightScanCNN(nn.Module):
    """4 unpadded convolutions with a max-pool after the first; [N, 60, 46] -> [N, 512]."""

    channels: tuple[int, ...]
    first_kernel: int
    leaky_slope: float

    @nn.compact
    def __call__(self, height_scan: jnp.ndarray) -> jnp.ndarray:
        x = height_scan[..., None]
        x = nn.Conv(self.channels[0], (self.first_kernel, self.first_kernel), padding="VALID")(x)
        x = nn.leaky_relu(x, self.leaky_slope)
        x = max_pool_same(x)
        for features in self.channels[1:]:
            x = nn.Conv(features, (3, 3), strides=(2, 2), padding="VALID")(x)
            x = nn.leaky_relu(x, self.leaky_slope)
        return x.reshape(x.shape[0], -1)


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
    """Perceptive forward dynamics model. Inputs are normalised with `normalize_history` first."""

    config: FDMConfig
    spec: InputSpec

    def setup(self):
        cfg = self.config
        self.history_encoder = GRU(cfg.history_hidden, cfg.history_layers, cfg.dropout)
        self.bottleneck = MLP(cfg.bottleneck_features, cfg.leaky_slope)
        if cfg.ablation != "no_height_scan":
            self.scan_encoder = HeightScanCNN(cfg.cnn_channels, cfg.cnn_first_kernel, cfg.leaky_slope)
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
        parts = {"no_past_state": [history_proprio], "no_proprio": [history_state]}.get(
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
