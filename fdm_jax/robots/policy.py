"""A trained locomotion policy as data: its networks' shape, its parameters, and deterministic inference.

`policy.msgpack` holds flax's msgpack of {"normalizer", "policy"} (brax's running observation statistics and
the policy network's parameters), and "value" (the value network's) where training goes on from it;
`policy.json` the sizes and configs needed to rebuild the networks. Loading builds brax's PPO networks from
the JSON and restores the arrays into them, so a checkpoint is read as arrays and never runs code (brax's
own `save_params` pickles).
"""

from __future__ import annotations

import dataclasses
import json
import pathlib
from typing import Callable

import jax
import jax.numpy as jnp
from flax import serialization

from fdm_jax.configs import config_from_dict
from fdm_jax.io import write_bytes_atomic, write_json_atomic

POLICY_FILE = "policy.msgpack"
META_FILE = "policy.json"


@dataclasses.dataclass(frozen=True)
class PolicyNetwork:
    """brax PPO networks: swish MLPs, Gaussian actions with a state-independent, log-parametrised std (rsl_rl's
    actor, as legged_gym trains it). brax's default tanh-normal is not used: its std is an output of the
    policy network, so `init_noise_std` does not apply to it, the entropy bonus grows the std state by
    state, and its mode saturates at +-1. The env clips actions to [-1, 1] (`learned.clip_action`).

    init_noise_std: the initial action noise, in action units; a residual policy starts near the scripted
    gait, so quieter than rsl_rl's 1.0. mean_init_scale: the variance scale of the mean head's initial
    weights (lecun's is 1), so that the first policy acts close to 0, which is the scripted trot. On a CPU
    PPO's updates, not the env, bound the training rate, so the value network is two layers (legged_gym:
    three of 512-256-128 on a GPU).

    Both networks read the observation standardised by brax's running statistics as
    (obs - mean) / (std + obs_std_guard), clipped to +-obs_clip (rsl_rl's empirical normalisation; brax's
    own divides by the std alone). Without the guard, the first batches on the locomotion world, whose
    robots spawn on flat platforms, set every height-scan cell's std to about 0.004 m (the base's bob), a
    0.35 m pit wall read as 90 standard deviations, and the policy's means reached +-40 within 0.5M steps
    (on the FDM's training world the cells' median std is 0.07 m).

    mean_bound: brax's `mean_clip_scale`, the action mean squashed to +-mean_bound by m / (1 + |m|). The env
    clips actions to [-1, 1], so a mean beyond the clip acts as the clip, and PPO pushes it outward unopposed
    wherever the clipped action pays: unbounded, means reached +-47 and the KL step 50 on the locomotion
    world within 2.5M steps, and a penalty on the excess did not bring them back. None: unbounded."""

    policy_hidden: tuple[int, ...] = (128, 128, 128)
    value_hidden: tuple[int, ...] = (256, 256)
    init_noise_std: float = 0.5
    mean_init_scale: float = 1e-4
    obs_std_guard: float = 0.01
    obs_clip: float | None = 10.0
    mean_bound: float | None = 1.0

    def normalize(self, obs: jnp.ndarray, stats) -> jnp.ndarray:
        """obs [..., observation_size] standardised by brax's `RunningStatisticsState` `stats`."""
        z = (obs - stats.mean) / (stats.std + self.obs_std_guard)
        return z if self.obs_clip is None else jnp.clip(z, -self.obs_clip, self.obs_clip)

    def factory(self):
        """brax's `network_factory`: the networks read the observation through `normalize`, whatever
        preprocessing `ppo.train` offers (it offers its running-statistics normaliser, as it is asked to)."""
        ppo_networks = _ppo_networks()

        def networks(observation_size: int, action_size: int, preprocess_observations_fn=None):
            return ppo_networks.make_ppo_networks(
                observation_size, action_size, preprocess_observations_fn=self.normalize,
                policy_hidden_layer_sizes=self.policy_hidden, value_hidden_layer_sizes=self.value_hidden,
                distribution_type="normal", noise_std_type="log", init_noise_std=self.init_noise_std,
                mean_clip_scale=self.mean_bound,
                mean_kernel_init_fn=jax.nn.initializers.variance_scaling,
                mean_kernel_init_kwargs={"scale": self.mean_init_scale, "mode": "fan_in", "distribution": "uniform"})
        return networks


def save_policy(out: pathlib.Path, normalizer, policy_params, meta: dict, value_params=None) -> None:
    """Write policy.msgpack and policy.json into `out` (meta: sizes, configs, steps; see `load_policy`);
    value_params too where PPO is to go on from it (`load_training_params`)."""
    out.mkdir(parents=True, exist_ok=True)
    state = {"normalizer": serialization.to_state_dict(normalizer),
             "policy": serialization.to_state_dict(policy_params)}
    if value_params is not None:
        state["value"] = serialization.to_state_dict(value_params)
    write_bytes_atomic(out / POLICY_FILE, serialization.msgpack_serialize(jax.device_get(state)))
    write_json_atomic(out / META_FILE, meta)


def _ppo_networks():
    """brax's PPO networks module, imported after `brax.training.acting` (brax's module initialisation order)."""
    from brax.training import acting  # noqa: F401
    from brax.training.agents.ppo import networks

    return networks


def _initial(networks, observation_size: int, key: str):
    """The untrained "normalizer", "policy" or "value" parameters of `networks`: what a checkpoint's arrays
    are restored into."""
    from brax.training.acme import running_statistics, specs

    if key == "normalizer":
        return running_statistics.init_state(specs.Array((observation_size,), jnp.dtype("float32")))
    return getattr(networks, f"{key}_network").init(jax.random.PRNGKey(0))


def _load(run: pathlib.Path, keys: tuple[str, ...]):
    """(brax PPO networks, the arrays of policy.msgpack's `keys` ("normalizer", "policy", "value") restored
    into their structure, policy.json's content) of the policy in `run`."""
    for path in (run / META_FILE, run / POLICY_FILE):
        if not path.exists():
            raise FileNotFoundError(f"{path} does not exist: pass a directory written by "
                                    "`python -m fdm_jax train-policy --out DIR`")
    meta = json.loads((run / META_FILE).read_text())
    network = config_from_dict(PolicyNetwork, meta["train_config"]["network"])
    networks = network.factory()(meta["observation_size"], meta["action_size"])
    state = serialization.msgpack_restore((run / POLICY_FILE).read_bytes())
    missing = [key for key in keys if key not in state]
    if missing:
        raise ValueError(f"{run / POLICY_FILE} holds no {', '.join(missing)} parameters: PPO goes on only from "
                         "a chunk's checkpoint (RUN/chunks/NNN/), which keeps the value network")
    params = tuple(serialization.from_state_dict(_initial(networks, meta["observation_size"], key), state[key])
                   for key in keys)
    return networks, params, meta


def load_training_params(run: pathlib.Path) -> tuple:
    """(normaliser, policy, value) parameters of a checkpoint in `run`, as brax's `ppo.train` takes them
    (`restore_params`)."""
    return _load(run, ("normalizer", "policy", "value"))[1]


def load_policy(run: pathlib.Path) -> tuple[Callable[[jnp.ndarray], jnp.ndarray], dict]:
    """(act, meta) of the policy in `run`: act(obs [..., observation_size]) -> action [..., action_size],
    deterministic (the distribution's mean, unclipped: `learned.clip_action` bounds it), pure JAX."""
    networks, params, meta = _load(run, ("normalizer", "policy"))
    inference = _ppo_networks().make_inference_fn(networks)(params, deterministic=True)

    def act(obs: jnp.ndarray) -> jnp.ndarray:
        return inference(obs, jax.random.PRNGKey(0))[0]
    return act, meta
