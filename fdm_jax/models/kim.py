"""The Kim et al. (2022) forward dynamics model, the paper's perceptive baseline, as a Flax linen module.

An observation MLP reads 10 history steps of (x, y, yaw, base linear and angular velocity) joined to the
360-ray 2D lidar (450 inputs) and sets the cell state of both layers of a 2-layer LSTM (hidden state
zero); the LSTM reads one command encoding per prediction step; two MLP heads read each LSTM output: a
collision logit and an xy displacement, summed over the steps into positions. No yaw is predicted.

Every MLP follows the authors' layout (docs/reference.md, Baselines): the first Dense is followed by a leaky
ReLU only; later hidden Dense layers by BatchNorm, leaky ReLU and dropout. BatchNorm keeps running
statistics in the `batch_stats` collection: training applies the model with `mutable=["batch_stats"]`
(`apply_train`), evaluation reads the running averages (`apply_eval`), so predictions never depend on
the rest of the batch.

The LSTM follows PyTorch's layout (gates i, f, g, o; separate input and hidden biases), so the
parameter count (412,407) equals that of the authors' architecture.

The functions after the module fill the `ModelFamily` slots (`fdm_jax.models.families`, and the trainer's in `fdm_jax.train.families`): `build`,
`init_variables`, `apply_train`, `apply_eval`, `kim_loss`, `predictions`, the empty input normaliser, and
`KimTrainDefaults`; a trained baseline then predicts through `load_model` like the FDM.
"""

import dataclasses
import functools
from typing import NamedTuple

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import optax

LIDAR_RAYS = 360
HISTORY_FEATURES = 9  # per history step: x, y, yaw, base linear velocity 3, base angular velocity 3
HIDDEN_INIT_GAIN = float(np.sqrt(2.0))  # orthogonal init with the gain of the authors' MLPs


@dataclasses.dataclass(frozen=True)
class KimConfig:
    """Architecture (docs/reference.md, Baselines: Kim et al. 2022).

    state_features: hidden widths of the observation MLP; its output width is `lstm_hidden` (the cell
    state). command_features: hidden widths of the command MLP, whose output is `command_encoding`.
    head_features: hidden widths of both heads. batch_norm_momentum: flax convention (running =
    momentum * running + (1 - momentum) * batch), 0.9 = PyTorch's default momentum 0.1.
    """

    state_features: tuple[int, ...] = (256, 256, 128, 128)
    command_features: tuple[int, ...] = (32,)
    command_encoding: int = 64
    lstm_hidden: int = 100
    lstm_layers: int = 2
    head_features: tuple[int, ...] = (64, 32, 16)
    dropout: float = 0.2
    leaky_slope: float = 0.01
    batch_norm_momentum: float = 0.9


@dataclasses.dataclass(frozen=True)
class KimLossConfig:
    """Term weights of `kim_loss` (docs/reference.md, Baselines)."""

    collision_weight: float = 2.0
    position_weight: float = 1.7


@dataclasses.dataclass(frozen=True)
class KimTrainDefaults:
    """The baseline's own training hyperparameters (docs/reference.md, Baselines: Adam 3e-4, batch 512)."""

    learning_rate: float = 3e-4
    batch_size: int = 512


class KimOutputs(NamedTuple):
    """collision_logit [N, T]; displacement [N, T, 2] per step; position [N, T, 2] base frame at t0, m."""

    collision_logit: jnp.ndarray
    displacement: jnp.ndarray
    position: jnp.ndarray


def kim_observation(history_state: jnp.ndarray, history_base_vel: jnp.ndarray, lidar: jnp.ndarray) -> jnp.ndarray:
    """The baseline's flat observation.

    Args:
      history_state: [N, H, >=4] (x m, y m, sin yaw, cos yaw, ...) in the frame of the newest history pose.
      history_base_vel: [N, H, 6] base linear (m/s) and angular (rad/s) velocity, base frame.
      lidar: [N, R] distance / 10 m, ray i at i deg counter-clockwise from base +x.

    Returns:
      [N, H * 9 + R]: per step (x, y, yaw, lin vel 3, ang vel 3), flattened oldest first, then the lidar.
    """
    yaw = jnp.arctan2(history_state[..., 2], history_state[..., 3])
    per_step = jnp.concatenate([history_state[..., :2], yaw[..., None], history_base_vel], axis=-1)
    return jnp.concatenate([per_step.reshape(per_step.shape[0], -1), lidar], axis=-1)


class BatchNormMLP(nn.Module):
    """Dense -> leaky ReLU, then (Dense -> BatchNorm -> leaky ReLU -> dropout) per further hidden width,
    then the output Dense. features = hidden widths + (output width,)."""

    features: tuple[int, ...]
    dropout: float
    leaky_slope: float
    momentum: float

    @nn.compact
    def __call__(self, x: jnp.ndarray, *, train: bool = False) -> jnp.ndarray:
        """x [..., in] -> [..., features[-1]]; BatchNorm statistics pool every leading axis."""
        dense = functools.partial(nn.Dense, kernel_init=nn.initializers.orthogonal(HIDDEN_INIT_GAIN))
        x = nn.leaky_relu(dense(self.features[0])(x), self.leaky_slope)
        for features in self.features[1:-1]:
            x = dense(features)(x)
            x = nn.BatchNorm(use_running_average=not train, momentum=self.momentum, epsilon=1e-5)(x)
            x = nn.leaky_relu(x, self.leaky_slope)
            x = nn.Dropout(self.dropout, deterministic=not train)(x)
        return dense(self.features[-1])(x)


def _lstm_scan(input_gates: jnp.ndarray, kernel_h: jnp.ndarray, bias_h: jnp.ndarray, cell0: jnp.ndarray) -> jnp.ndarray:
    """Runs one LSTM layer over time from a zero hidden state and the given cell state.

    Args:
      input_gates: [N, T, 4h] x_t W_i + b_i for gates (i, f, g, o).
      kernel_h: [h, 4h]; bias_h: [4h].
      cell0: [N, h] initial cell state.

    Returns:
      hidden outputs [N, T, h].
    """
    hidden = kernel_h.shape[0]

    def step(carry, gates_i):
        h, c = carry
        gates = gates_i + h @ kernel_h + bias_h
        i, f, g, o = (gates[:, k * hidden : (k + 1) * hidden] for k in range(4))
        c = jax.nn.sigmoid(f) * c + jax.nn.sigmoid(i) * jnp.tanh(g)
        h = jax.nn.sigmoid(o) * jnp.tanh(c)
        return (h, c), h

    _, outputs = jax.lax.scan(step, (jnp.zeros_like(cell0), cell0), jnp.swapaxes(input_gates, 0, 1))
    return jnp.swapaxes(outputs, 0, 1)


class CellInitLSTM(nn.Module):
    """Stacked LSTM whose layers all start from the same cell state; dropout between layers."""

    hidden: int
    layers: int
    dropout: float

    @nn.compact
    def __call__(self, inputs: jnp.ndarray, cell0: jnp.ndarray, *, train: bool = False) -> jnp.ndarray:
        """inputs [N, T, in]; cell0 [N, hidden]; returns outputs [N, T, hidden]."""
        outputs = inputs
        for layer in range(self.layers):
            if layer > 0:
                outputs = nn.Dropout(self.dropout, deterministic=not train)(outputs)
            gates = nn.Dense(4 * self.hidden, name=f"layer{layer}_input")(outputs)
            kernel_h = self.param(f"layer{layer}_kernel_h", nn.initializers.orthogonal(), (self.hidden, 4 * self.hidden))
            bias_h = self.param(f"layer{layer}_bias_h", nn.initializers.zeros, (4 * self.hidden,))
            outputs = _lstm_scan(gates, kernel_h, bias_h, cell0)
        return outputs


class KimFDM(nn.Module):
    """The Kim et al. forward dynamics model (see the module docstring)."""

    config: KimConfig

    def setup(self):
        cfg = self.config
        mlp = functools.partial(
            BatchNormMLP, dropout=cfg.dropout, leaky_slope=cfg.leaky_slope, momentum=cfg.batch_norm_momentum
        )
        self.state_encoder = mlp(cfg.state_features + (cfg.lstm_hidden,))
        self.command_encoder = mlp(cfg.command_features + (cfg.command_encoding,))
        self.recurrence = CellInitLSTM(cfg.lstm_hidden, cfg.lstm_layers, cfg.dropout)
        self.collision_head = mlp(cfg.head_features + (1,))
        self.displacement_head = mlp(cfg.head_features + (2,))

    def encode_observation(self, observation: jnp.ndarray, *, train: bool = False) -> jnp.ndarray:
        """observation [N, 450] from `kim_observation` -> LSTM cell state [N, lstm_hidden]."""
        return self.state_encoder(observation, train=train)

    def forecast(self, cell: jnp.ndarray, commands: jnp.ndarray, *, train: bool = False) -> KimOutputs:
        """Predicts the outcome of command sequences.

        Args:
          cell: [N, lstm_hidden] or [1, lstm_hidden] (shared by all sequences) from `encode_observation`.
          commands: [N, T, 3] (vx m/s, vy m/s, yaw rate rad/s), base frame, each held one prediction step.

        Returns:
          KimOutputs with shapes [N, T], [N, T, 2], [N, T, 2].
        """
        cell = jnp.broadcast_to(cell, commands.shape[:1] + cell.shape[1:])
        latents = self.recurrence(self.command_encoder(commands, train=train), cell, train=train)
        collision_logit = self.collision_head(latents, train=train)[..., 0]
        displacement = self.displacement_head(latents, train=train)
        return KimOutputs(collision_logit, displacement, jnp.cumsum(displacement, axis=1))

    def __call__(self, history_state, history_base_vel, lidar, commands, *, train: bool = False) -> KimOutputs:
        """Arguments as in `kim_observation` and `forecast`."""
        observation = kim_observation(history_state, history_base_vel, lidar)
        return self.forecast(self.encode_observation(observation, train=train), commands, train=train)


INPUT_FIELDS = ("history_state", "history_base_vel", "lidar", "commands")


def build(config: KimConfig, input_shapes: dict) -> KimFDM:
    """The module for windows of these per-window shapes ({field: shape}); the input widths follow them."""
    history_len = input_shapes["history_state"][0]
    if tuple(input_shapes["history_base_vel"]) != (history_len, 6):
        raise ValueError(
            f"history_base_vel has per-window shape {tuple(input_shapes['history_base_vel'])}, expected "
            f"({history_len}, 6) (linear and angular base velocity per history step); check the dataset"
        )
    return KimFDM(config)


def kim_inputs(windows: dict) -> dict:
    """The window fields the model reads, as float32 arrays; raises naming a missing field."""
    missing = [name for name in INPUT_FIELDS if name not in windows]
    if missing:
        raise ValueError(f"windows lack {missing}: the Kim et al. model needs {list(INPUT_FIELDS)}")
    return {name: jnp.asarray(windows[name], jnp.float32) for name in INPUT_FIELDS}


def init_variables(model: KimFDM, key: jax.Array, windows: dict) -> dict:
    """{'params', 'batch_stats'} for inputs shaped like `windows` (any batch size >= 1)."""
    return dict(model.init(key, **kim_inputs(windows)))


def apply_train(model: KimFDM, variables: dict, windows: dict, key: jax.Array) -> tuple[KimOutputs, dict]:
    """Training forward pass (dropout on, batch statistics): (outputs, {'batch_stats': updated})."""
    outputs, updates = model.apply(
        variables, **kim_inputs(windows), train=True, rngs={"dropout": key}, mutable=["batch_stats"]
    )
    return outputs, dict(updates)


def apply_eval(model: KimFDM, variables: dict, windows: dict) -> KimOutputs:
    """Evaluation forward pass (dropout off, running batch statistics)."""
    return model.apply(variables, **kim_inputs(windows), train=False)


def kim_loss(
    outputs: KimOutputs,
    future_pose: jnp.ndarray,
    future_failure: jnp.ndarray,
    cfg: KimLossConfig,
    sample_weight: jnp.ndarray | None = None,
) -> tuple[jnp.ndarray, dict]:
    """The baseline's loss: collision_weight * BCE(max over the horizon) + position_weight * squared error.

    The trajectory's collision probability is the largest per-step one (sigmoid is monotone, so the max
    is taken over logits); its label is whether any step failed. The squared error is summed over the
    steps and x, y, as the authors' trainer does, and averaged over samples.

    Args:
      outputs: model outputs; collision_logit [N, T], position [N, T, 2].
      future_pose: [N, T, >=2] true (x, y, ...), base frame at t0, frozen after the first failure.
      future_failure: [N, T] bool.
      cfg: term weights.
      sample_weight: [N] (1 for real samples, 0 for padding); all ones if None.

    Returns:
      (scalar loss, dict of the unweighted terms 'collision' and 'position').
    """
    if sample_weight is None:
        sample_weight = jnp.ones(future_failure.shape[:1])
    weight_sum = jnp.maximum(jnp.sum(sample_weight), 1e-9)
    trajectory_failed = jnp.any(future_failure, axis=1).astype(jnp.float32)
    bce = optax.sigmoid_binary_cross_entropy(jnp.max(outputs.collision_logit, axis=1), trajectory_failed)
    squared = jnp.sum(jnp.square(outputs.position - future_pose[..., :2]), axis=(1, 2))
    terms = {
        "collision": jnp.sum(bce * sample_weight) / weight_sum,
        "position": jnp.sum(squared * sample_weight) / weight_sum,
    }
    loss = cfg.collision_weight * terms["collision"] + cfg.position_weight * terms["position"]
    return loss, terms


def poses_without_yaw(position: jnp.ndarray) -> jnp.ndarray:
    """position [..., T, 2] -> pose [..., T, 4] (x, y, sin = 0, cos = 1): the model predicts no yaw."""
    ones = jnp.ones(position.shape[:-1] + (1,), position.dtype)
    return jnp.concatenate([position, jnp.zeros_like(ones), ones], axis=-1)


def predictions(outputs: KimOutputs) -> tuple[jnp.ndarray, jnp.ndarray]:
    """The common prediction interface: (future_pose [N, T, 4], failure_prob [N, T]).

    future_pose is (x m, y m, sin yaw = 0, cos yaw = 1), base frame at t0: the model predicts no yaw.
    failure_prob[:, k] is the largest collision probability over steps 0..k: monotone like the labels
    ("failed by the end of step k"), and "any step > 0.5" is the max-over-horizon decision it was trained on.
    """
    failure_prob = jax.lax.cummax(jax.nn.sigmoid(outputs.collision_logit), axis=1)
    return poses_without_yaw(outputs.position), failure_prob


# The baseline reads its inputs unscaled (the lidar is already distance / 10 m in [0, 1]; the MLPs' BatchNorm
# adapts to the rest), so its input statistics are an empty pytree that checkpoints store like any other.


def fit_normalizer(dataset, indices: np.ndarray) -> dict:
    """No statistics: {} (the trainer's `fit_normalizer` slot)."""
    return {}


def normalize(windows: dict, stats: dict) -> dict:
    """The windows unchanged (the trainer's `normalize` slot)."""
    return windows


def normalizer_template(input_shapes: dict) -> dict:
    """{} (the structure `fit_normalizer` returns, to restore checkpoints into)."""
    return {}
