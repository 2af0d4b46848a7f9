"""Time-correlated velocity commands for data collection (paper appendix, docs/reference.md "Command sampling").

A command is (vx m/s, vy m/s, yaw rate rad/s) in the base frame, held for ``hold_s``. Commands come in
segments of ``redraw_every`` commands; each segment picks a sampler and its parameters afresh, and the
command carries on from where the previous segment left it:
- linear (``linear_fraction`` of segments): beta ~ U(beta_min, 1) per segment; each command
  a_{t+1} = beta a_t + (1 - beta) a_rand with a fresh a_rand ~ U(range), so beta sets the smoothness.
- normal (the rest): sigma ~ U(0, sigma_max) per dim and segment; a_{t+1} ~ N(a_t, sigma), a random walk.
Both are clipped to the ranges. Everything is a pure function of explicit keys: ``jax.vmap`` over envs.
`random_command_rollout` drives a `fdm_jax.sim.rollout.Simulator` with them (collection's default).
"""

from __future__ import annotations

import dataclasses
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from fdm_jax.keys import check_key
from fdm_jax.sim import rollout
from fdm_jax.sim.env import CONTROL_DT
from fdm_jax.terrain.grid import World


@dataclasses.dataclass(frozen=True)
class CommandConfig:
    """Command sampling (docs/reference.md defaults: the training ranges).

    vx_range, vy_range, yaw_rate_range: (min, max) per command dim; override them for other uses (the
    planner's ranges are vx (-0.1, 1.0), vy (-0.1, 0.1), yaw (-0.66, 0.66)) and set vy_range = (0, 0)
    for a platform that cannot move sideways.
    hold_s: s each command is held: the rollout's hold (``rollout.COMMAND_HOLD_TICKS`` control ticks), to
    which windows and models are laid out; another value is refused.
    redraw_every: commands per segment before the sampler and its parameters are drawn again.
    linear_fraction: probability that a segment uses the linear sampler.
    beta_min: lower bound of the linear sampler's correlation. The paper leaves it open; 0.3 is the lower
    end of the planner's own time correlation (0.3-0.6), so training covers the command statistics the
    planner produces and smoother ones up to constant commands (beta -> 1).
    sigma_scale: sigma_max = sigma_scale * half the range width, per dim (the authors' 0.3).
    """

    vx_range: tuple[float, float] = (-0.1, 1.5)
    vy_range: tuple[float, float] = (-0.4, 0.4)
    yaw_rate_range: tuple[float, float] = (-1.0, 1.0)
    hold_s: float = 0.5
    redraw_every: int = 10
    linear_fraction: float = 0.6
    beta_min: float = 0.3
    sigma_scale: float = 0.3

    def __post_init__(self):
        for name in ("vx_range", "vy_range", "yaw_rate_range"):
            lo, hi = getattr(self, name)
            if lo > hi:
                raise ValueError(f"CommandConfig.{name} = {(lo, hi)}: the minimum exceeds the maximum")
        if self.redraw_every < 1:
            raise ValueError(f"CommandConfig.redraw_every = {self.redraw_every}: must be at least 1")
        hold = rollout.COMMAND_HOLD_TICKS * CONTROL_DT
        if abs(self.hold_s - hold) > 1e-9:
            raise ValueError(f"CommandConfig.hold_s = {self.hold_s}: the rollout holds each command {hold} s "
                             "(rollout.COMMAND_HOLD_TICKS), which windows and models assume; leave it at that")
        if not 0.0 <= self.linear_fraction <= 1.0:
            raise ValueError(f"CommandConfig.linear_fraction = {self.linear_fraction}: must be in [0, 1]")
        if not 0.0 <= self.beta_min <= 1.0:
            raise ValueError(f"CommandConfig.beta_min = {self.beta_min}: must be in [0, 1]")
        if self.sigma_scale < 0:
            raise ValueError(f"CommandConfig.sigma_scale = {self.sigma_scale}: must be non-negative")

    @property
    def low(self) -> jnp.ndarray:
        """[3] lower bounds (vx, vy, yaw rate)."""
        return jnp.array([self.vx_range[0], self.vy_range[0], self.yaw_rate_range[0]], jnp.float32)

    @property
    def high(self) -> jnp.ndarray:
        """[3] upper bounds (vx, vy, yaw rate)."""
        return jnp.array([self.vx_range[1], self.vy_range[1], self.yaw_rate_range[1]], jnp.float32)


@struct.dataclass
class CommandState:
    """Per-env sampler state.

    command: [3] the command now being held. linear: [] bool, the segment's sampler (else normal).
    beta: [] linear correlation; sigma: [3] normal step size per dim. age: [] int32, commands issued in
    the current segment, ``command`` included.
    """

    command: jnp.ndarray
    linear: jnp.ndarray
    beta: jnp.ndarray
    sigma: jnp.ndarray
    age: jnp.ndarray


def _draw_segment(key: jax.Array, cfg: CommandConfig) -> tuple[jnp.ndarray, jnp.ndarray, jnp.ndarray]:
    """(linear [] bool, beta [], sigma [3]) for a new segment."""
    k_mode, k_beta, k_sigma = jax.random.split(key, 3)
    linear = jax.random.bernoulli(k_mode, cfg.linear_fraction)
    beta = jax.random.uniform(k_beta, (), minval=cfg.beta_min, maxval=1.0)
    sigma_max = cfg.sigma_scale * 0.5 * (cfg.high - cfg.low)
    sigma = jax.random.uniform(k_sigma, (3,)) * sigma_max
    return linear, beta, sigma


def command_init(key: jax.Array, cfg: CommandConfig = CommandConfig()) -> CommandState:
    """A fresh sampler: the first command uniform in the ranges, the first segment drawn."""
    k_cmd, k_seg = jax.random.split(check_key(key))
    linear, beta, sigma = _draw_segment(k_seg, cfg)
    command = jax.random.uniform(k_cmd, (3,), minval=cfg.low, maxval=cfg.high)
    return CommandState(command=command, linear=linear, beta=beta, sigma=sigma, age=jnp.ones((), jnp.int32))


def command_next(state: CommandState, key: jax.Array, cfg: CommandConfig = CommandConfig()
                 ) -> tuple[CommandState, jnp.ndarray]:
    """The next command ([3]) and the state that issued it; starts a new segment when the current one is full."""
    k_seg, k_rand, k_noise = jax.random.split(check_key(key), 3)
    new_segment = state.age >= cfg.redraw_every
    fresh = _draw_segment(k_seg, cfg)
    linear, beta, sigma = (jnp.where(new_segment, f, old) for f, old in
                           zip(fresh, (state.linear, state.beta, state.sigma)))
    a_rand = jax.random.uniform(k_rand, (3,), minval=cfg.low, maxval=cfg.high)
    linear_step = beta * state.command + (1.0 - beta) * a_rand
    normal_step = state.command + sigma * jax.random.normal(k_noise, (3,))
    command = jnp.clip(jnp.where(linear, linear_step, normal_step), cfg.low, cfg.high)
    age = jnp.where(new_segment, 1, state.age + 1).astype(jnp.int32)
    return CommandState(command=command, linear=linear, beta=beta, sigma=sigma, age=age), command


def sample_command_sequence(key: jax.Array, n_commands: int, cfg: CommandConfig = CommandConfig()) -> jnp.ndarray:
    """[n_commands, 3] commands of one env from a fresh sampler (the first is ``command_init``'s)."""
    if n_commands < 1:
        raise ValueError(f"sample_command_sequence: n_commands = {n_commands}, must be at least 1")
    k_init, k_steps = jax.random.split(check_key(key))
    state = command_init(k_init, cfg)
    _, rest = jax.lax.scan(lambda s, k: command_next(s, k, cfg), state, jax.random.split(k_steps, n_commands - 1))
    return jnp.concatenate([state.command[None], rest], axis=0)


# --- driving a simulator with them -------------------------------------------------------------------


def command_schedule(key: jax.Array, n_envs: int, n_ticks: int, cfg: CommandConfig) -> np.ndarray:
    """Time-correlated commands for every env, one per 0.5 s hold: [N, n_commands, 3]."""
    n_commands = -(-n_ticks // rollout.COMMAND_HOLD_TICKS)
    keys = jax.random.split(check_key(key), n_envs)
    return np.asarray(jax.vmap(lambda k: sample_command_sequence(k, n_commands, cfg))(keys))


# Restart poses drawn per env slot and simulated second: more than a slot uses unless its episodes are
# shorter than that (then the poses are reused in turn).
RESPAWNS_PER_ENV_S = 0.5


def random_command_rollout(platform, world: World, backend: str, key: jax.Array, n_envs: int, seconds: float,
                           command_cfg: CommandConfig = CommandConfig(),
                           simulator: rollout.Simulator | None = None,
                           progress: Callable[[int], None] | None = None,
                           respawn: bool = True) -> dict[str, np.ndarray]:
    """Spawn n_envs robots on `world` and drive them with random time-correlated commands.

    Returns the records as numpy arrays [N, T, ...] with T = seconds / 0.02 + 1 (see `TickRecord`).
    respawn: an env that failed or left the world starts a new episode at a fresh spawn point (`episode`
    counts them); False keeps it frozen to the end. Pass a `simulator` to reuse its compiled functions.
    """
    check_key(key)  # before a simulator is built
    sim = simulator or rollout.Simulator(platform, world, backend)
    n_ticks = int(round(seconds / CONTROL_DT))
    spawn_key, command_key, respawn_key = jax.random.split(key, 3)
    qpos, qvel = sim.spawn(int(jax.random.randint(spawn_key, (), 0, 2**31 - 1)), n_envs)
    pool = None
    if respawn:
        per_env = max(1, int(np.ceil(RESPAWNS_PER_ENV_S * seconds)))
        pool = sim.spawn_pool(int(jax.random.randint(respawn_key, (), 0, 2**31 - 1)), n_envs, per_env)
    schedule = command_schedule(command_key, n_envs, n_ticks, command_cfg)
    return sim.run(qpos, qvel, lambda t: schedule[:, t // rollout.COMMAND_HOLD_TICKS], n_ticks, progress,
                   respawn=pool)
