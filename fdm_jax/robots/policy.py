"""A trained locomotion policy as data: its networks' shape, its parameters, and deterministic inference.

`policy.msgpack` holds flax's msgpack of {"normalizer", "policy"} (brax's running observation statistics and
the policy network's parameters); `policy.json` the sizes and configs needed to rebuild the networks. Loading
builds brax's PPO networks from the JSON and restores the arrays into them, so a checkpoint is read as
arrays and never runs code (brax's own `save_params` pickles).
"""

from __future__ import annotations

import dataclasses
import functools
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
    """brax PPO networks (swish MLPs, tanh-normal actions). init_noise_std: the initial action noise; a
    residual policy starts near the scripted gait, so it starts quieter than brax's 1.0. On a CPU PPO's
    updates, not the env, bound the training rate, so the value network is two layers (legged_gym: three of
    512-256-128 on a GPU)."""

    policy_hidden: tuple[int, ...] = (128, 128, 128)
    value_hidden: tuple[int, ...] = (256, 256)
    init_noise_std: float = 0.3

    def factory(self):
        from brax.training.agents.ppo import networks as ppo_networks

        return functools.partial(ppo_networks.make_ppo_networks, policy_hidden_layer_sizes=self.policy_hidden,
                                 value_hidden_layer_sizes=self.value_hidden, init_noise_std=self.init_noise_std)


def save_policy(out: pathlib.Path, normalizer, policy_params, meta: dict) -> None:
    """Write policy.msgpack and policy.json into `out` (meta: sizes, configs, steps; see `load_policy`)."""
    state = {"normalizer": serialization.to_state_dict(normalizer),
             "policy": serialization.to_state_dict(policy_params)}
    write_bytes_atomic(out / POLICY_FILE, serialization.msgpack_serialize(jax.device_get(state)))
    write_json_atomic(out / META_FILE, meta)


def _templates(network: PolicyNetwork, observation_size: int, action_size: int):
    from brax.training import acting  # noqa: F401  (brax's module initialisation order)
    from brax.training.acme import running_statistics, specs
    from brax.training.agents.ppo import networks as ppo_networks

    networks = network.factory()(observation_size, action_size,
                                 preprocess_observations_fn=running_statistics.normalize)
    normalizer = running_statistics.init_state(specs.Array((observation_size,), jnp.dtype("float32")))
    policy = networks.policy_network.init(jax.random.PRNGKey(0))
    return networks, ppo_networks.make_inference_fn(networks), normalizer, policy


def load_policy(run: pathlib.Path) -> tuple[Callable[[jnp.ndarray], jnp.ndarray], dict]:
    """(act, meta) of the policy in `run`: act(obs [..., observation_size]) -> action [..., action_size]
    in [-1, 1], deterministic (the distribution's mode), pure JAX."""
    meta_path, params_path = run / META_FILE, run / POLICY_FILE
    for path in (meta_path, params_path):
        if not path.exists():
            raise FileNotFoundError(f"{path} does not exist: pass a directory written by "
                                    "`python -m fdm_jax train-policy --out DIR`")
    meta = json.loads(meta_path.read_text())
    network = config_from_dict(PolicyNetwork, meta["train_config"]["network"])
    _, make_policy, normalizer, policy = _templates(network, meta["observation_size"], meta["action_size"])
    state = serialization.msgpack_restore(params_path.read_bytes())
    normalizer = serialization.from_state_dict(normalizer, state["normalizer"])
    policy = serialization.from_state_dict(policy, state["policy"])
    inference = make_policy((normalizer, policy), deterministic=True)

    def act(obs: jnp.ndarray) -> jnp.ndarray:
        return inference(obs, jax.random.PRNGKey(0))[0]
    return act, meta
