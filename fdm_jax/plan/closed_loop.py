"""The planner in the loop with simulated robots: a per-robot policy replanning every few control ticks.

`ClosedLoop` runs any per-robot policy `(params, grid, state, history, key) -> (state, command, info)`
every `replan_ticks` ticks. On the `mujoco` backend it steps on the host with the Simulator's compiled
tick halves; on `mjx` observe, plan and step of a chunk of planning events are one jitted `lax.scan`.
`planning_policy` is MPPI on the observation a robot would have online (`fdm_jax.plan.observe`).
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from fdm_jax.plan import mppi, observe
from fdm_jax.plan.api import select_inputs
from fdm_jax.plan.model import PlanningModel
from fdm_jax.sim import env as env_lib
from fdm_jax.sim import rollout
from fdm_jax.sim.backends import MjxBackend
from fdm_jax.terrain.grid import HeightGrid


@dataclasses.dataclass(frozen=True)
class GoalSampler:
    """Random goals for planner-generated data: distance_m from the robot, uniform bearing; a goal is
    redrawn once the robot is within reached_m of it."""

    distance_m: tuple[float, float] = (2.0, 6.0)
    reached_m: float = 0.5

    def draw(self, key: jax.Array, xy_world: jnp.ndarray) -> jnp.ndarray:
        """[2] goal, world m, around xy_world [2]."""
        distance_key, bearing_key = jax.random.split(key)
        distance = jax.random.uniform(distance_key, (), minval=self.distance_m[0], maxval=self.distance_m[1])
        bearing = jax.random.uniform(bearing_key, (), minval=-jnp.pi, maxval=jnp.pi)
        return xy_world + distance * jnp.stack([jnp.cos(bearing), jnp.sin(bearing)])


@struct.dataclass
class PolicyState:
    """One robot's policy state: the planner's warm start (mean [T, 3]) and its goal [2], world m."""

    planner: mppi.PlannerState
    goal_world: jnp.ndarray


def planning_policy(model: PlanningModel, cfg: mppi.MPPIConfig,
                    obs_cfg: observe.ObservationConfig = observe.ObservationConfig(),
                    goals: GoalSampler | None = None) -> Callable:
    """The per-robot policy `(params, grid, state, history, key) -> (state, command [3], PlanInfo)`.

    history: TickRecord [S, ...] (see `observe`); the goal stays fixed, or with `goals` is redrawn on arrival
    and drawn where a NaN goal stands (`restarted_policy_state`).
    """

    def policy(params, grid: HeightGrid, state: PolicyState, history: env_lib.TickRecord, key: jax.Array):
        newest = jax.tree.map(lambda x: x[-1], history)
        goal = state.goal_world
        if goals is not None:
            goal_key, key = jax.random.split(key)
            arrived = jnp.linalg.norm(newest.pos_world[:2] - goal) < goals.reached_m
            # A NaN goal means none yet (a robot that has just respawned): it gets one where it stands.
            goal = jnp.where(arrived | jnp.any(jnp.isnan(goal)), goals.draw(goal_key, newest.pos_world[:2]), goal)
        # Traced here, so this checks the fields' shapes against the model's inputs at compile time.
        inputs = select_inputs(model, observe.observation_from_history(history, grid, obs_cfg), ())
        goal_robot = observe.goal_in_robot_frame(goal, newest)
        planner, command, info = mppi.plan_step(model, cfg, params, state.planner, inputs, goal_robot, key)
        return PolicyState(planner, goal), command, info

    return policy


def restarted_policy_state(cfg: mppi.MPPIConfig, n: int) -> PolicyState:
    """Batched state [N] a respawned robot restarts from: standing still, no goal yet (NaN; the policy
    draws one with its GoalSampler)."""
    return initial_policy_state(cfg, np.full((n, 2), np.nan, np.float32))


def initial_policy_state(cfg: mppi.MPPIConfig, goal_world: np.ndarray) -> PolicyState:
    """Batched start state for goals [N, 2] world m: every planner standing still."""
    mean = mppi.initial_mean(cfg)
    n = len(goal_world)
    return PolicyState(mppi.PlannerState(jnp.broadcast_to(mean, (n,) + mean.shape)),
                       jnp.asarray(goal_world, jnp.float32))


@dataclasses.dataclass(frozen=True)
class LoopResult:
    """records: dict of [N, T+1, ...] arrays as `Simulator.run` returns them (T: ticks run; the loop may
    stop early), `episode` included. decisions: the policy state each planning event started from, leaves
    [E, N, ...]."""

    records: dict[str, np.ndarray]
    decisions: Any


def event_keys(keys: jax.Array, event) -> jax.Array:
    """Per-robot keys [N] of planning event `event`: each robot's stream depends on its own key only, so an
    episode plans the same whichever batch it runs in."""
    return jax.vmap(jax.random.fold_in, in_axes=(0, None))(keys, event)


class ClosedLoop:
    """A per-robot policy (see `planning_policy`) in the loop with a Simulator's envs.

    run(...) replans every `replan_ticks` ticks from each env's history buffer and holds the command in
    between. chunk_events: planning events per compiled scan on the mjx backend. on_decide(phys, state),
    host backend only, is called with the envs' true states before each planning event (the oracle planner
    plans from them). With a respawn pool, an
    env that fails or leaves the world restarts there (`Simulator.respawn`) with a fresh history buffer
    and the policy state `fresh_state` (e.g. `restarted_policy_state`).
    """

    def __init__(self, sim: rollout.Simulator, policy: Callable, replan_ticks: int,
                 obs_cfg: observe.ObservationConfig = observe.ObservationConfig(), chunk_events: int = 50,
                 on_decide: Callable[[Any, env_lib.EnvState], None] | None = None):
        if replan_ticks < 1:
            raise ValueError(f"replan_ticks = {replan_ticks}: replan every 1 or more control ticks")
        if on_decide is not None and isinstance(sim.backend, MjxBackend):
            raise ValueError("on_decide runs on the host before each planning event: use the mujoco backend")
        self.sim, self.policy, self.replan_ticks, self.chunk_events = sim, policy, replan_ticks, chunk_events
        self.on_decide = on_decide
        batched = jax.vmap(policy, in_axes=(None, None, 0, 0, 0))

        def decide(params, grid, state, history, keys, event):
            new_state, command, _ = batched(params, grid, state, history, event_keys(keys, event))
            return new_state, command

        self._decide = decide
        self._decide_jit = jax.jit(decide)
        self._init_history = jax.jit(jax.vmap(functools.partial(observe.init_history, cfg=obs_cfg)))
        self._push_jit = jax.jit(jax.vmap(observe.push_record))
        self._policy_jit = jax.jit(policy)
        self._fresh_parts = jax.jit(self._fresh_parts_of)
        self.obs_cfg = obs_cfg

    def _fresh_parts_of(self, record, history, policy_state, restarted, fresh_state):
        """(history, policy state) with the restarted envs' [N] history started again from their new record
        and their policy state taken from `fresh_state`."""
        def pick(old, new):
            return jnp.where(restarted.reshape((-1,) + (1,) * (new.ndim - 1)), new, old)

        return (jax.tree.map(pick, history, self._init_history(record)),
                jax.tree.map(pick, policy_state, fresh_state))

    def _restart(self, terrain, phys, state, history, policy_state, episode, pool, fresh_state):
        """Respawns the envs that ended (pure JAX on mjx, the physics on the host for MuJoCo C) with a fresh
        history and policy state. Returns the five updated parts."""
        phys, state, new_episode = self.sim.respawn(terrain, phys, state, episode, pool)
        history, policy_state = self._fresh_parts(state.record, history, policy_state, new_episode != episode,
                                                  fresh_state)
        return phys, state, history, policy_state, new_episode

    def replay(self, params, result: LoopResult, keys: jax.Array, env: int, event: int):
        """Re-runs planning event `event` of env `env` from a finished run: (command [3], PlanInfo).

        The command equals the one the loop executed (the observation is a pure function of the records);
        the PlanInfo holds the event's candidates, which the loop does not keep.
        """
        state = jax.tree.map(lambda x: jnp.asarray(x[event, env]), result.decisions)
        history = history_at(result.records, env, event * self.replan_ticks, self.obs_cfg)
        key = jax.random.fold_in(keys[env], event)
        _, command, info = self._policy_jit(params, self.sim.terrain.grid, state, history, key)
        return np.asarray(command), jax.tree.map(np.asarray, info)

    def run(self, qpos: np.ndarray, qvel: np.ndarray, params, policy_state, keys: jax.Array, n_ticks: int,
            stop: Callable[[env_lib.TickRecord], bool] | None = None,
            progress: Callable[[int], None] | None = None, respawn: np.ndarray | None = None,
            fresh_state=None) -> LoopResult:
        """Runs N envs from (qpos [N, nq], qvel [N, nv]) for up to n_ticks ticks.

        params: the policy's parameters; policy_state: batched [N, ...]; keys: [N] one PRNG key per env.
        stop(record) -> bool, asked with the batched current record at every planning event (MuJoCo C) or
        before every chunk of `chunk_events` events (MJX, which runs a chunk as one scan): end early (when
        every episode is over); it must not hold before the first event. progress(ticks_done) is called
        as ticks complete. respawn: restart poses [N, K, nq] (`Simulator.spawn_pool`) with fresh_state,
        the batched policy state restarted envs take; None keeps ended envs frozen (the benchmark's
        episodes end there).
        """
        if (respawn is None) != (fresh_state is None):
            raise ValueError("respawn and fresh_state go together: give both (restart poses and the policy "
                             "state restarted envs take) or neither")
        sim = self.sim
        phys, state = sim.initial(qpos, qvel)
        history = self._init_history(state.record)
        restart = None if respawn is None else (jnp.asarray(respawn, jnp.float32), fresh_state)
        run = self._run_mjx if isinstance(sim.backend, MjxBackend) else self._run_host
        records, commands, decisions, episodes = run(phys, state, history, params, policy_state, keys, n_ticks,
                                                     stop, progress, restart)
        if not commands:
            raise ValueError("stop(record) held before the first planning event, so nothing ran: start the "
                             "loop with at least one episode that is not over, and n_ticks >= 1")
        decisions = jax.tree.map(lambda *xs: np.stack([np.asarray(x) for x in xs]), *decisions)
        return LoopResult(rollout.stack_records(records, np.concatenate(commands), episodes), decisions)

    def _run_host(self, phys, state, history, params, policy_state, keys, n_ticks, stop, progress, restart):
        records, commands, decisions = [state.record], [], []
        episode = jnp.zeros(len(keys), jnp.int32)
        episodes = [np.asarray(episode)]
        command = None
        for tick in range(n_ticks):
            if tick % self.replan_ticks == 0:
                if stop is not None and stop(jax.tree.map(np.asarray, state.record)):
                    break
                decisions.append(policy_state)
                if self.on_decide is not None:
                    self.on_decide(phys, state)
                policy_state, command = self._decide_jit(params, self.sim.terrain.grid, policy_state, history,
                                                         keys, tick // self.replan_ticks)
            phys, state = self.sim.host_tick(phys, state, command)
            history = self._push_jit(history, state.record)
            records.append(state.record)
            episodes.append(np.asarray(episode))
            commands.append(np.asarray(command)[None])
            if restart is not None and np.asarray(state.frozen).any():
                phys, state, history, policy_state, episode = self._restart(
                    self.sim.terrain, phys, state, history, policy_state, episode, *restart)
            if progress:
                progress(tick + 1)
        return records, commands, decisions, episodes

    def _run_mjx(self, phys, state, history, params, policy_state, keys, n_ticks, stop, progress, restart):
        records, commands, decisions = [jax.tree.map(np.asarray, state.record)], [], []
        episodes = [np.zeros(len(keys), np.int32)]
        n_events = -(-n_ticks // self.replan_ticks)
        carry = (phys, state, history, policy_state, jnp.zeros(len(keys), jnp.int32))
        for first in range(0, n_events, self.chunk_events):
            if stop is not None and stop(jax.tree.map(np.asarray, carry[1].record)):
                break
            events = jnp.arange(first, first + self.chunk_events)
            carry, ((recs, eps), chunk_commands, chunk_decisions) = self._scan_events(
                params, self.sim.terrain, carry, keys, events, restart)
            # recs: [E, R, N, ...] -> ticks in order, clipped at n_ticks.
            ticks = min(n_ticks - first * self.replan_ticks, self.chunk_events * self.replan_ticks)
            recs = jax.tree.map(lambda x: np.asarray(x).reshape((-1,) + x.shape[2:])[:ticks], recs)
            records.extend(jax.tree.map(lambda x, i=i: x[i], recs) for i in range(ticks))
            episodes.extend(np.asarray(eps).reshape((-1,) + eps.shape[2:])[:ticks])
            commands.append(np.repeat(np.asarray(chunk_commands), self.replan_ticks, axis=0)[:ticks])
            n_decisions = -(-ticks // self.replan_ticks)
            decisions.extend(jax.tree.map(lambda x, i=i: x[i], chunk_decisions) for i in range(n_decisions))
            if progress:
                progress(first * self.replan_ticks + ticks)
        return records, commands, decisions, episodes

    @functools.cached_property
    def _scan_events(self):
        sim, replan = self.sim, self.replan_ticks
        push = jax.vmap(observe.push_record)

        def tick(terrain, command, restart, carry, _):
            phys, state, history, policy_state, episode = carry
            phys, state = sim.tick(terrain, phys, state, command)
            carry = (phys, state, push(history, state.record), policy_state, episode)
            out = (state.record, episode)
            if restart is not None:
                carry = jax.lax.cond(jnp.any(state.frozen), lambda c: self._restart(terrain, *c, *restart),
                                     lambda c: c, carry)
            return carry, out

        def scan_events(params, terrain, carry, keys, events, restart):
            def event(carry, e):
                phys, state, history, policy_state, episode = carry
                new_policy_state, command = self._decide(params, terrain.grid, policy_state, history, keys, e)
                carry, recs = jax.lax.scan(functools.partial(tick, terrain, command, restart),
                                           (phys, state, history, new_policy_state, episode), None, length=replan)
                return carry, (recs, command, policy_state)
            return jax.lax.scan(event, carry, events)

        return jax.jit(scan_events)


def history_at(records: dict[str, np.ndarray], env: int, tick: int,
               obs_cfg: observe.ObservationConfig = observe.ObservationConfig()) -> env_lib.TickRecord:
    """The history buffer env `env` held at `tick`, rebuilt from the loop's records: ticks before the
    episode's first record repeat it, as the loop's buffer starts (at tick 0, and again at a respawn)."""
    others = np.flatnonzero(records["episode"][env, :tick + 1] != records["episode"][env, tick])
    start = others[-1] + 1 if others.size else 0
    ticks = np.clip(tick - np.arange(obs_cfg.buffer_ticks - 1, -1, -1), start, None)
    fields = env_lib.TickRecord.__dataclass_fields__
    return env_lib.TickRecord(**{name: jnp.asarray(records[name][env, ticks]) for name in fields})
