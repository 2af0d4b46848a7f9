"""Model Predictive Path Integral planning over a forward dynamics model (paper, MPPI; docs/reference.md).

One planner call, for one robot (vmap it for many):
1. encode the observation once (`model.encode`); the encoding is shared by every candidate;
2. k times: sample a population of command sequences around the mean (time-correlated, truncated normal
   noise, clipped to the command ranges; the unperturbed mean is candidate 0), forecast their futures,
   score them (`rewards.candidate_rewards`) and move the mean to the exponentially weighted average;
3. execute the first command of the best candidate seen (the paper) or of the final mean, and keep the
   executed sequence shifted by one step as the next call's mean (warm start); optionally something safer
   where that plan is one the model itself rates risky (`MPPIConfig.unsafe_plan`).

Everything is a pure function of explicit arrays and keys: no Python-side state, no host callbacks, so a
step can be jitted, vmapped over robots and run inside `lax.scan`.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from fdm_jax.exported import PlanInfo, PlannerState
from fdm_jax.models.integrate import PREDICTION_DT_S
from fdm_jax.plan.model import PlanningModel
from fdm_jax.plan.rewards import RewardConfig, candidate_rewards, highest_risk, risk_cost

EXECUTE_CHOICES = ("best", "mean")
UNSAFE_PLAN_CHOICES = ("execute", "stop", "least_risky")


@dataclasses.dataclass(frozen=True)
class MPPIConfig:
    """The sampling planner (docs/reference.md, Planner (MPPI); defaults for the quadruped in simulation).

    population: candidates per iteration (512 in simulation, 2048 on the robot).
    iterations: k, refinements per call (1-3).
    horizon: prediction steps, each command held dt_s seconds (10 x 0.5 s, fixed by the models).
    command_low, command_high: (vx m/s, vy m/s, yaw rate rad/s) range of every sampled command.
    noise_fraction: noise standard deviation as a fraction of each command's range width (about 0.9).
    time_correlation: beta in [0, 1): per-step noise n_t = beta n_{t-1} + (1 - beta) e_t (0.3-0.6).
    temperature: gamma of the exponential weights exp((R - R_max) / gamma) (1).
    execute: "best" (the paper: the highest-reward candidate seen in any iteration) or "mean" (the final
      weighted mean); its first command is returned and it is the next call's warm start.
    shared_encoding: encode the observation once for all candidates (True) or once per candidate (False,
      the naive rollout, kept to measure what the sharing saves).
    explore: probability that a call executes a candidate of its last iteration drawn uniformly instead of
      its plan (0, the benchmark's: never). For planner-driven data: a planner only executes what its
      model rates safe, so the candidates the model wrongly rates risky would never be labelled.
    unsafe_plan: what a call does where the plan it would execute is risky by the reward's own rule (some
      step's failure probability above rewards.risk_threshold; never without a risk term): "execute" it
      all the same (the paper: the risk term only ranks candidates), "stop" (the stop command, and the next
      call starts from standing still) or "least_risky": execute the last iteration's candidate whose
      highest step probability is lowest. With the paper's flat risk cost every risky candidate scores
      alike but for its goal term, so the best of them is the one that heads on into danger
      (`RewardConfig.risk_grade` ranks them by risk inside the optimisation instead).
    rewards: the reward's weights and thresholds.
    """

    population: int = 512
    iterations: int = 2
    horizon: int = 10
    dt_s: float = PREDICTION_DT_S
    command_low: tuple[float, float, float] = (-0.1, -0.1, -0.66)
    command_high: tuple[float, float, float] = (1.0, 0.1, 0.66)
    noise_fraction: float = 0.9
    time_correlation: float = 0.5
    temperature: float = 1.0
    execute: str = "best"
    shared_encoding: bool = True
    explore: float = 0.0
    unsafe_plan: str = "execute"
    rewards: RewardConfig = RewardConfig()

    def __post_init__(self):
        if self.population < 2:
            raise ValueError(f"MPPIConfig.population = {self.population}: need at least 2 candidates")
        if self.iterations < 1:
            raise ValueError(f"MPPIConfig.iterations = {self.iterations}: need at least 1")
        if self.dt_s != PREDICTION_DT_S:
            raise ValueError(f"MPPIConfig.dt_s = {self.dt_s}: the models predict steps of {PREDICTION_DT_S} s, "
                             "which is what a command is held; leave dt_s at its default")
        if len(self.command_low) != 3 or len(self.command_high) != 3:
            raise ValueError(f"MPPIConfig.command_low/high = {self.command_low} / {self.command_high}: give "
                             "(vx, vy, yaw rate) bounds, three numbers each")
        for dim, (lo, hi) in enumerate(zip(self.command_low, self.command_high)):
            if lo > hi:
                raise ValueError(f"MPPIConfig command range of dim {dim} is ({lo}, {hi}): low must not exceed high")
        if self.noise_fraction < 0:
            raise ValueError(f"MPPIConfig.noise_fraction = {self.noise_fraction}: must not be negative")
        if not 0.0 <= self.time_correlation < 1.0:
            raise ValueError(f"MPPIConfig.time_correlation = {self.time_correlation}: must lie in [0, 1)")
        if self.temperature <= 0:
            raise ValueError(f"MPPIConfig.temperature = {self.temperature}: must be positive")
        if not 0.0 <= self.explore <= 1.0:
            raise ValueError(f"MPPIConfig.explore = {self.explore}: a probability in [0, 1]")
        if self.execute not in EXECUTE_CHOICES:
            raise ValueError(f"MPPIConfig.execute = {self.execute!r}: choose one of {EXECUTE_CHOICES}")
        if self.unsafe_plan not in UNSAFE_PLAN_CHOICES:
            raise ValueError(f"MPPIConfig.unsafe_plan = {self.unsafe_plan!r}: choose one of {UNSAFE_PLAN_CHOICES}")
        if self.population <= self.rewards.neighbours:
            raise ValueError(
                f"MPPIConfig.population = {self.population} must exceed rewards.neighbours = {self.rewards.neighbours}"
            )

    @classmethod
    def for_platform(cls, platform: str, **overrides) -> "MPPIConfig":
        """The planner for a platform: a skid-steer ("wheeled") robot gets no sideways command."""
        if platform == "wheeled":
            overrides = {"command_low": (-0.1, 0.0, -0.66), "command_high": (1.0, 0.0, 0.66), **overrides}
        return cls(**overrides)


@struct.dataclass
class Population:
    """One iteration's candidates [K, T, 3], their reward [K], weights [K] and what evaluate returned."""

    commands: jnp.ndarray
    reward: jnp.ndarray
    weights: jnp.ndarray
    aux: Any


def command_bounds(cfg: MPPIConfig) -> tuple[jnp.ndarray, jnp.ndarray]:
    """(low [3], high [3]) of every command."""
    return jnp.asarray(cfg.command_low, jnp.float32), jnp.asarray(cfg.command_high, jnp.float32)


def initial_mean(cfg: MPPIConfig) -> jnp.ndarray:
    """[T, 3]: standing still (the zero command, clipped into the ranges)."""
    low, high = command_bounds(cfg)
    return jnp.broadcast_to(jnp.clip(0.0, low, high), (cfg.horizon, 3))


def correlation_matrix(horizon: int, beta: float) -> np.ndarray:
    """[T, T] M with n = M e for n_0 = e_0, n_t = beta n_{t-1} + (1 - beta) e_t (lower triangular)."""
    t = np.arange(horizon)
    lag = t[:, None] - t[None, :]
    matrix = np.where(lag >= 0, (1.0 - beta) * beta ** np.maximum(lag, 0), 0.0)
    # The first noise sample enters undamped so that the executed first command explores fully.
    matrix[:, 0] = beta ** t
    return matrix.astype(np.float32)


def sample_candidates(key: jax.Array, mean: jnp.ndarray, cfg: MPPIConfig) -> jnp.ndarray:
    """Command sequences around the mean.

    Args:
      key: PRNG key.
      mean: [T, 3] (vx, vy, yaw rate).

    Returns:
      [K, T, 3] within the command ranges; candidate 0 is the mean itself, so an iteration never loses a
      good warm start to unlucky samples.
    """
    low, high = command_bounds(cfg)
    mean = jnp.clip(mean, low, high)
    sigma = cfg.noise_fraction * (high - low)
    # A zero-width range (a wheeled robot's vy) gets no noise; a unit scale keeps the bounds finite there.
    scale = jnp.where(sigma > 0, sigma, 1.0)
    unit = jax.random.truncated_normal(
        key, (low - mean) / scale, (high - mean) / scale, (cfg.population - 1,) + mean.shape
    )
    noise = jnp.where(sigma > 0, unit * sigma, 0.0)
    correlated = jnp.einsum("ts,ksc->ktc", correlation_matrix(cfg.horizon, cfg.time_correlation), noise)
    perturbed = jnp.clip(mean + correlated, low, high)
    return jnp.concatenate([mean[None], perturbed], axis=0)


def exponential_weights(reward: jnp.ndarray, temperature: float) -> jnp.ndarray:
    """[K] -> [K]: w_i = exp((R_i - R_max) / gamma) / sum_j exp((R_j - R_max) / gamma)."""
    return jax.nn.softmax(reward / temperature)


def optimize(
    evaluate: Callable[[jnp.ndarray], tuple[jnp.ndarray, Any]],
    mean: jnp.ndarray,
    key: jax.Array,
    cfg: MPPIConfig,
) -> tuple[jnp.ndarray, Population]:
    """k MPPI iterations from a mean.

    Args:
      evaluate: commands [K, T, 3] -> (reward [K], aux pytree), the higher the better.
      mean: [T, 3] starting mean.
      key: PRNG key.

    Returns:
      (plan [T, 3] per `cfg.execute`, the last iteration's Population).
    """

    def iteration(carry, key):
        mean, best_reward, best_commands = carry
        commands = sample_candidates(key, mean, cfg)
        reward, aux = evaluate(commands)
        weights = exponential_weights(reward, cfg.temperature)
        new_mean = jnp.einsum("k,ktc->tc", weights, commands)
        top = jnp.argmax(reward)
        improved = reward[top] > best_reward
        best_reward = jnp.where(improved, reward[top], best_reward)
        best_commands = jnp.where(improved, commands[top], best_commands)
        return (new_mean, best_reward, best_commands), Population(commands, reward, weights, aux)

    if cfg.explore:
        # Split only when exploring, so that every other planner draws the same candidates as before.
        key, explore_key = jax.random.split(key)
    init = (mean, jnp.array(-jnp.inf, mean.dtype), mean)
    (final_mean, _, best_commands), populations = jax.lax.scan(
        iteration, init, jax.random.split(key, cfg.iterations)
    )
    last = jax.tree_util.tree_map(lambda x: x[-1], populations)
    plan = best_commands if cfg.execute == "best" else final_mean
    if cfg.explore:
        coin_key, pick_key = jax.random.split(explore_key)
        drawn = last.commands[jax.random.randint(pick_key, (), 0, last.commands.shape[0])]
        plan = jnp.where(jax.random.uniform(coin_key) < cfg.explore, drawn, plan)
    return plan, last


def shift_plan(plan: jnp.ndarray) -> jnp.ndarray:
    """[T, 3] -> [T, 3]: one step on, the last command repeated (the next call starts 1 step later)."""
    return jnp.concatenate([plan[1:], plan[-1:]], axis=0)


def unless_risky(plan: jnp.ndarray, plan_failure: jnp.ndarray, commands: jnp.ndarray, failure_prob: jnp.ndarray,
                 cfg: MPPIConfig) -> jnp.ndarray:
    """The plan [T, 3], or where its forecast plan_failure [1, T] is risky (`rewards.risk_cost`) the
    alternative `cfg.unsafe_plan` names: the stop sequence, or of the candidates commands [K, T, 3] with
    failure_prob [K, T] the one whose highest step probability (over the steps the risk term counts) is
    lowest."""
    risky = risk_cost(plan_failure, cfg.rewards)[0] > 0
    if cfg.unsafe_plan == "stop":
        alternative = initial_mean(cfg)
    else:
        alternative = commands[jnp.argmin(highest_risk(failure_prob, cfg.rewards))]
    return jnp.where(risky, alternative, plan)


def make_predictor(
    model: "PlanningModel", params: Any, observation: dict, shared_encoding: bool = True
) -> Callable[[jnp.ndarray], tuple[jnp.ndarray, jnp.ndarray]]:
    """The function that forecasts command sequences from one observation.

    Args:
      model: a `PlanningModel` (encode, forecast); params: its parameters.
      observation: one robot's input fields (see `PlanningModel`).
      shared_encoding: encode now, once, and broadcast the encoding over all candidates (True), or encode a
        copy of the observation per candidate inside every forecast (False, the naive rollout).

    Returns:
      commands [K, T, 3] -> (pose [K, T, 4] (x, y, sin, cos) robot frame at t0, failure_prob [K, T]).
    """
    if shared_encoding:
        encoding = model.encode(params, observation)

        def forecast(commands):
            return model.forecast(params, encoding, commands)
    else:

        def forecast(commands):
            copies = jax.tree_util.tree_map(
                lambda x: jnp.broadcast_to(x, (commands.shape[0],) + jnp.shape(x)), observation
            )

            def one(obs, command_seq):
                pose, failure_prob = model.forecast(params, model.encode(params, obs), command_seq[None])
                return pose[0], failure_prob[0]

            return jax.vmap(one)(copies, commands)

    def predict(commands):
        pose, failure_prob = forecast(commands)
        n, horizon = commands.shape[:2]
        if pose.shape != (n, horizon, 4) or failure_prob.shape != (n, horizon):
            raise ValueError(
                f"model.forecast returned pose {pose.shape} and failure_prob {failure_prob.shape} for commands "
                f"{commands.shape}; the planning protocol needs {(n, horizon, 4)} and {(n, horizon)}"
            )
        return pose, failure_prob

    return predict


def rollout(
    model: "PlanningModel", params: Any, observation: dict, commands: jnp.ndarray, shared_encoding: bool = True
) -> tuple[jnp.ndarray, jnp.ndarray]:
    """Forecasts commands [K, T, 3] from one observation; arguments and result as in `make_predictor`."""
    return make_predictor(model, params, observation, shared_encoding)(commands)


def plan_step(
    model: "PlanningModel",
    cfg: MPPIConfig,
    params: Any,
    state: PlannerState,
    observation: dict,
    goal_xy: jnp.ndarray,
    key: jax.Array,
) -> tuple[PlannerState, jnp.ndarray, PlanInfo]:
    """One planner call for one robot.

    Args:
      model, params: the planning model and its parameters.
      cfg: planner configuration.
      state: PlannerState with mean [T, 3].
      observation: one robot's input fields.
      goal_xy: [2] goal position, m, robot frame.
      key: PRNG key.

    Returns:
      (next state (the executed plan shifted one step), command [3] to execute now, PlanInfo). On a NaN or
      inf observation or goal (a sensor dropout) the command is the stop command (zero, clipped into the
      ranges), the state is kept and `info.valid` is false: under jit nothing can raise, so it is flagged.
    """
    # Built outside the iterations so the shared encoding is computed once per call, not once per iteration.
    predict = make_predictor(model, params, observation, cfg.shared_encoding)

    def evaluate(commands):
        pose, failure_prob = predict(commands)
        rewards = candidate_rewards(pose, failure_prob, goal_xy, cfg.rewards)
        return rewards.reward, (pose, failure_prob, rewards)

    plan, last = optimize(evaluate, state.mean, key, cfg)
    pose, failure_prob, rewards = last.aux
    if cfg.unsafe_plan != "execute":
        plan = unless_risky(plan, predict(plan[None])[1], last.commands, failure_prob, cfg)
    leaves = jax.tree_util.tree_leaves(observation) + [goal_xy]
    valid = jnp.all(jnp.stack([jnp.all(jnp.isfinite(x)) for x in leaves]))
    info = PlanInfo(commands=last.commands, pose=pose, failure_prob=failure_prob, rewards=rewards,
                    weights=last.weights, plan=plan, valid=valid)
    stop = initial_mean(cfg)[0]
    return (PlannerState(mean=jnp.where(valid, shift_plan(plan), state.mean)), jnp.where(valid, plan[0], stop),
            info)
