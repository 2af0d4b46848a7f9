"""The policy-training env: our quadruped on one of our worlds, in brax's `Env` interface.

A policy acts at 50 Hz (`fdm_jax.sim.env.CONTROL_DT`) with a residual over the scripted trot's joint
targets, as the learned platform runs it (`fdm_jax.robots.learned.residual_ctrl`): ctrl = trot(command) +
action_scale * action, the policy's Gaussian action clipped to [-1, 1]^12. A zero action walks exactly the scripted gait, so PPO
starts from a robot that walks and learns what the trot gets wrong, with far fewer samples than a policy
that must first learn to stand.
Commands come from the collection's own time-correlated sampler (`fdm_jax.data.commands`, a new one every
0.5 s), the distribution the policy will be driven by. Episodes end at the env's failure labels
(`fdm_jax.sim.failure`) or after `episode_s`.

Everything but the physics is pure JAX on one env (brax's `VmapWrapper` vmaps it); the physics is MJX
(`MjxBackend.advance_one`) or MuJoCo C (`HostTick`, one callback per batch), chosen by `backend`.

Rewards are legged_gym's rough-terrain set (``RewardScales``), each scaled by the control period.
Observations are `learned.policy_observation`'s. Spawns follow legged_gym's terrain curriculum
(``Curriculum``) on its terrain grid (the ``locomotion`` world): each env climbs or drops a level of
difficulty at each episode's end.
"""

from __future__ import annotations

import copy
import dataclasses

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from brax.envs.base import Env, State, Wrapper
from brax.envs.wrappers.training import EpisodeWrapper, VmapWrapper

from fdm_jax.data import commands as commands_lib
from fdm_jax.geometry import rotate_2d
from fdm_jax.robots import learned, sensors
from fdm_jax.robots.platforms import scripted_platform
from fdm_jax.robots.kinematics import feet_world, knees_world
from fdm_jax.sim import env as env_lib
from fdm_jax.sim import failure as failure_lib
from fdm_jax.sim.backends import HostTick, MjxBackend, resolve_backend
from fdm_jax.sim.rollout import COMMAND_HOLD_TICKS
from fdm_jax.sim.scene import build_model
from fdm_jax.terrain import sample_spawns
from fdm_jax.terrain.grid import height_at
from fdm_jax.terrain.worlds import WorldConfig, build_world, curriculum_spawns


# What the env does beyond its config's fields; a change of its semantics changes this name, so that
# train-policy refuses to resume a run made under others.
ENV_REVISION = ("fresh-spawn restarts, terrain curriculum demoting by the commanded displacement, "
                "heading-referenced velocity tracking, observed")


@dataclasses.dataclass(frozen=True)
class RewardScales:
    """legged_gym's `LeggedRobotCfg.rewards.scales` (rough terrain), per second (multiplied by the tick).

    tracking_*: exp(-error^2 / tracking_sigma), the linear velocity measured in the reference heading (the
    episode's first heading turned by every yaw rate commanded since, `learned.next_reference_yaw`; the
    policy observes its error), not in the base frame: in the base frame a robot that turns away from a
    step and walks on along it tracks its command perfectly, and policies learned to do so (legged_gym
    tracks a commanded heading for the same reason); feet_air_time: (air time - 0.5 s) at each touchdown while
    commanded to move; collision: knees within `knee_clearance` of the terrain (legged_gym penalises thigh
    and shank contact forces, which the physics state the env keeps does not hold, so the knees'
    kinematics stand in for them).
    """

    tracking_lin_vel: float = 1.0
    tracking_ang_vel: float = 0.5
    lin_vel_z: float = -2.0
    ang_vel_xy: float = -0.05
    torques: float = -1e-5
    action_rate: float = -0.01
    feet_air_time: float = 1.0
    collision: float = -1.0
    termination: float = -1.0 / env_lib.CONTROL_DT  # -1 per failure, whatever the tick
    tracking_sigma: float = 0.25
    knee_clearance: float = 0.05


# Metrics beside the reward terms: an ended episode's curriculum level and the metres it walked from its
# spawn (train-policy logs their means over the training episodes, `episode/curriculum_level`).
CURRICULUM_METRICS = ("curriculum_level", "walked_m")


@dataclasses.dataclass(frozen=True)
class Curriculum:
    """legged_gym's terrain curriculum. On the ``locomotion`` world a level is a row of its patches
    (`fdm_jax.terrain.worlds.CurriculumTerrain`); on any other world the spawn points are ranked by the
    terrain's roughness around them (the largest height difference from the spawn's own within
    `roughness_radius_m`) into `levels` bins of equal size, level 0 the smoothest. An env starts at a level
    below `initial_levels`; at each episode's end it moves up a level if it ended at least `promote_m` from
    its spawn, down one if it ended less than `demote_fraction` as far from it as its commands would have
    taken it (`next_commanded_xy`: legged_gym's commands hold a heading, so there that distance is speed x
    time; ours turn, and 42 % of the collection's 20 s command sequences end less than half their path's
    length from where they began, so that rule demoted robots that tracked exactly); an env that passes the
    top level restarts at a random one, as legged_gym's do. levels = 1: every spawn point at every
    restart, no curriculum."""

    levels: int = 10
    initial_levels: int = 3
    roughness_radius_m: float = 1.0
    promote_m: float = 4.0
    demote_fraction: float = 0.5

    def __post_init__(self):
        if self.levels < 1 or not 1 <= self.initial_levels <= self.levels:
            raise ValueError(f"Curriculum: levels = {self.levels} and initial_levels = {self.initial_levels} must "
                             "satisfy 1 <= initial_levels <= levels")


def spawn_roughness(grid, xy: np.ndarray, radius_m: float, samples: int = 9) -> np.ndarray:
    """[N] m: the largest |terrain height - height at the spawn| over a square grid of samples x samples
    points within `radius_m` of each spawn point xy [N, 2] (world m)."""
    offsets = np.linspace(-radius_m, radius_m, samples)
    square = np.stack(np.meshgrid(offsets, offsets), axis=-1).reshape(-1, 2)
    disk = square[np.linalg.norm(square, axis=1) <= radius_m]
    around = np.asarray(height_at(grid, jnp.asarray(xy[:, None, :] + disk[None], jnp.float32)))
    here = np.asarray(height_at(grid, jnp.asarray(xy, jnp.float32)))
    return np.abs(around - here[:, None]).max(axis=1)


def level_spawns(world, cfg: "LocomotionConfig") -> tuple[np.ndarray, np.ndarray]:
    """Spawn poses by curriculum level: xy [levels, spawn_points // levels, 2] world m and yaw [levels, ...]
    rad. On the ``locomotion`` world its rows are the levels (`curriculum_spawns`); on any other world
    the spawn points are ranked by `spawn_roughness` into levels of equal size, smoothest first."""
    levels = cfg.curriculum.levels
    if world.name == "locomotion":
        world_levels = WorldConfig().curriculum.levels
        if levels != world_levels:
            raise ValueError(f"LocomotionConfig.curriculum.levels = {levels}, but the locomotion world has "
                             f"{world_levels} rows of difficulty: set levels = {world_levels}")
        return curriculum_spawns(world, cfg.world_seed, cfg.spawn_points // levels)
    xy, yaw = sample_spawns(world, cfg.world_seed, cfg.spawn_points)
    per_level = len(xy) // levels
    if per_level < 1:
        raise ValueError(f"LocomotionConfig: {cfg.spawn_points} spawn points cannot fill {levels} curriculum "
                         "levels: raise spawn_points or lower levels")
    order = np.argsort(spawn_roughness(world.grid(), xy, cfg.curriculum.roughness_radius_m), kind="stable")
    ranked = order[:per_level * levels].reshape(levels, per_level)
    return xy[ranked], yaw[ranked]


def next_commanded_xy(commanded_xy: jnp.ndarray, ref_yaw: jnp.ndarray, command: jnp.ndarray,
                      dt: float) -> jnp.ndarray:
    """Where [2] (world m, from the spawn) the commands held so far would have taken a robot that tracked
    them exactly, one tick of `command` [3] (vx, vy, yaw rate) on in the reference heading `ref_yaw` []."""
    return commanded_xy + dt * rotate_2d(command[:2], ref_yaw)


def next_level(cfg: Curriculum, level: jnp.ndarray, walked_m: jnp.ndarray, commanded_m: jnp.ndarray,
               key: jax.Array) -> jnp.ndarray:
    """The level [] int32 an env restarts at after an episode at `level` that ended `walked_m` from its
    spawn where its commands would have taken it `commanded_m` from there (`Curriculum`)."""
    up = walked_m >= cfg.promote_m
    down = (walked_m < cfg.demote_fraction * commanded_m) & ~up
    level = jnp.maximum(level + up.astype(jnp.int32) - down.astype(jnp.int32), 0)
    return jnp.where(level >= cfg.levels, jax.random.randint(key, (), 0, cfg.levels), level)


@dataclasses.dataclass(frozen=True)
class Randomisation:
    """legged_gym's domain randomisation, on both physics paths: `variants` models, each with every geom's
    sliding friction scaled by a draw from `friction_scale` and `added_base_mass_kg` added to the base
    (`fdm_jax.sim.backends.RANDOMISED_FIELDS`), env i of a training batch on variant i % variants for all its episodes
    (variants = 0: none)."""

    variants: int = 16
    friction_scale: tuple[float, float] = (0.5, 1.25)
    added_base_mass_kg: tuple[float, float] = (-1.0, 1.0)
    seed: int = 0


def randomised_models(model: mujoco.MjModel, cfg: Randomisation) -> tuple[mujoco.MjModel, ...]:
    """`cfg.variants` copies of `model` with drawn friction and base mass (`Randomisation`)."""
    rng = np.random.default_rng(cfg.seed)
    base = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "base")
    variants = []
    for _ in range(cfg.variants):
        variant = copy.deepcopy(model)
        variant.geom_friction[:, 0] *= rng.uniform(*cfg.friction_scale)
        variant.body_mass[base] += rng.uniform(*cfg.added_base_mass_kg)
        variants.append(variant)
    return tuple(variants)


@dataclasses.dataclass(frozen=True)
class LocomotionConfig:
    """platform: the learned platform this trains, on its body and trot (`scripted_platform`: `quadruped`
    perceptive; `quadruped_quiet` blind). residual: the action scale and whether the policy observes the
    height scan. world/world_seed: the terrain (`build_world`); ``locomotion``, legged_gym's grid of
    terrain that can all be walked, by default: on the FDM's training world, with walls, pits and 0.4 m
    steps no robot crosses, policies learned to stop at every edge, stairs included. push_*: a random base
    velocity change (m/s, horizontal) every push_interval_s, legged_gym's disturbance. randomisation:
    friction and base mass."""

    platform: str = "quadruped"
    world: str = "locomotion"
    world_seed: int = 0
    spawn_points: int = 4096
    episode_s: float = 20.0
    residual: learned.ResidualConfig = learned.ResidualConfig()
    push_interval_s: float = 8.0
    push_max_mps: float = 0.5
    randomisation: Randomisation = Randomisation()
    curriculum: Curriculum = Curriculum()
    commands: commands_lib.CommandConfig = commands_lib.CommandConfig()
    rewards: RewardScales = RewardScales()

    @property
    def episode_ticks(self) -> int:
        return int(round(self.episode_s / env_lib.CONTROL_DT))


def default_config() -> LocomotionConfig:
    return LocomotionConfig()


class LocomotionEnv(Env):
    """brax `Env`: reset(key [2]) -> State; step(State, action [12]) -> State, one env (vmap for a batch).

    State.pipeline_state is the physics state (HostTick's [nstate] vector or mjx.Data); State.info holds
    the controller, command sampler, failure state, actions, feet air time, tick, key, curriculum and the
    reference heading velocity tracking is measured in (`RewardScales`). A step
    that ends an episode (`done`) returns its reward and `done` with the state of a new episode at a fresh
    spawn point of the env's next curriculum level (`advance`, then `restart`): brax's `AutoResetWrapper`,
    which returns an env to its first spawn every time, is replaced by `wrap_for_training`, which restarts
    a batch's ended envs only on the ticks where one ended. The episode length passed to brax must be
    `cfg.episode_ticks`.
    """

    def __init__(self, cfg: LocomotionConfig = LocomotionConfig(), backend: str = "auto"):
        self.cfg = cfg
        self.platform = scripted_platform(cfg.platform)
        self.world = build_world(cfg.world, cfg.world_seed)
        self.grid = self.world.grid()
        self.model = build_model(self.platform.mjcf_path, self.world)
        self.env_cfg = env_lib.default_config(self.model)
        self.colliders = failure_lib.BoxColliders.from_model(self.model, "base")
        variants = randomised_models(self.model, cfg.randomisation)
        if resolve_backend(backend) == "mjx":
            self.physics = MjxBackend(self.model, variants=variants)
        else:
            self.physics = HostTick(self.model, variants=variants)
        xy, yaw = level_spawns(self.world, cfg)
        # [levels, per level, ...]: where an episode of each curriculum level may start (`Curriculum`).
        self.level_xy, self.level_yaw = jnp.asarray(xy, jnp.float32), jnp.asarray(yaw, jnp.float32)

    # brax's Env interface -----------------------------------------------------------------------------

    @property
    def observation_size(self) -> int:
        return learned.observation_size(self.cfg.residual, self.platform.n_joints)

    @property
    def action_size(self) -> int:
        return self.platform.n_joints

    @property
    def backend(self) -> str:
        return self.physics.__class__.__name__

    def reset(self, rng: jax.Array) -> State:
        """rng: brax's raw key data [2] uint32 (State.info keeps raw data too, as brax's wrappers do). The env
        starts at a random curriculum level below `Curriculum.initial_levels`."""
        k_level, k_start = jax.random.split(jax.random.wrap_key_data(rng))
        level = jax.random.randint(k_level, (), 0, self.cfg.curriculum.initial_levels)
        state = self._start(jax.random.key_data(k_start), level)
        # The physics variant stays the env's across restarts (`_start` leaves it alone). An env on its own
        # runs variant 0; a training batch spreads its envs over the variants (`wrap_for_training`).
        state.info["variant"] = jnp.zeros((), jnp.int32)
        return state

    def _start(self, rng: jax.Array, level: jnp.ndarray) -> State:
        """A new episode at a random spawn point of curriculum `level` []."""
        k_spawn, k_cmd, k_next = jax.random.split(jax.random.wrap_key_data(rng), 3)
        i = jax.random.randint(k_spawn, (), 0, self.level_xy.shape[1])
        qpos = env_lib.spawn_qpos(self.platform, self.grid, self.level_xy[level, i], self.level_yaw[level, i])
        qvel = jnp.zeros(self.model.nv)
        physics = self.physics.init_one(qpos, qvel)
        qpos, qvel = self.physics.qpos_qvel(physics)
        sampler = commands_lib.command_init(k_cmd, self.cfg.commands)
        controller = self.platform.controller_init(qpos)
        info = {"controller": controller, "failure": failure_lib.FailureState.initial(),
                "action": jnp.zeros(self.action_size), "air_time": jnp.zeros(4), "sampler": sampler,
                "command": sampler.command, "tick": jnp.zeros((), jnp.int32), "rng": jax.random.key_data(k_next),
                "level": level.astype(jnp.int32), "spawn_xy": qpos[:2], "commanded_xy": jnp.zeros(2),
                "ref_yaw": sensors.base_kinematics(qpos, qvel).yaw}
        obs = self._observe(qpos, qvel, sampler.command, info["action"], controller, info["ref_yaw"])
        metrics = {name: jnp.zeros(()) for name in self._reward_names() + CURRICULUM_METRICS}
        return State(physics, obs, jnp.zeros(()), jnp.zeros(()), metrics, info)

    def step(self, state: State, action: jax.Array) -> State:
        return self.restart(self.advance(state, action))

    def restart(self, state: State) -> State:
        """`state` where it is not `done`; else a new episode at a fresh spawn point of the curriculum level
        the ended one earns (`next_level`)."""
        info = state.info
        k_restart, k_level = jax.random.split(jax.random.fold_in(jax.random.wrap_key_data(info["rng"]), 1))
        # `advance` measured the distance walked on the episode's last tick, the one that ends it.
        fresh = self._start(jax.random.key_data(k_restart),
                            next_level(self.cfg.curriculum, info["level"], state.metrics["walked_m"],
                                       jnp.linalg.norm(info["commanded_xy"]), k_level))
        mine = {k: fresh.info[k] for k in fresh.info}
        restarted = jax.tree.map(lambda new, old: jnp.where(state.done > 0, new, old),
                                 (fresh.pipeline_state, fresh.obs, mine),
                                 (state.pipeline_state, state.obs, {k: info[k] for k in mine}))
        return state.replace(pipeline_state=restarted[0], obs=restarted[1], info={**info, **restarted[2]})

    def advance(self, state: State, action: jax.Array) -> State:
        """One tick, without restarting an ended episode (`restart` does)."""
        cfg, info = self.cfg, state.info
        action = learned.clip_action(action)
        qpos0, qvel0 = self.physics.qpos_qvel(state.pipeline_state)
        command = info["command"]
        controller, trot_ctrl = self.platform.controller_step(info["controller"], qpos0, qvel0, command, self.grid)
        ctrl = learned.residual_ctrl(cfg.residual, trot_ctrl, action)
        rng, k_push, k_cmd = jax.random.split(jax.random.wrap_key_data(info["rng"]), 3)
        physics = self.physics.advance_one(state.pipeline_state, ctrl, info["variant"])
        qpos, qvel = self.physics.qpos_qvel(physics)

        base = sensors.base_kinematics(qpos, qvel)
        failure, _ = failure_lib.failure_step(info["failure"], self.grid, base, command, self.colliders,
                                              env_lib.CONTROL_DT, self.env_cfg.failure)
        finite = jnp.all(jnp.isfinite(qpos)) & jnp.all(jnp.isfinite(qvel))
        inside = env_lib.inside_world(self.grid, qpos[:2], self.env_cfg.edge_margin)
        failed = failure.failed | ~finite
        tick = info["tick"] + 1
        done = failed | ~inside | (tick >= cfg.episode_ticks)

        contact = self._feet_contact(qpos)
        air_time = info["air_time"] + env_lib.CONTROL_DT
        touchdown = contact & (air_time > env_lib.CONTROL_DT)
        ref_yaw = learned.next_reference_yaw(info["ref_yaw"], command, env_lib.CONTROL_DT)
        terms = self._reward_terms(base, qpos, qvel, ctrl, action, info["action"], command, ref_yaw, air_time,
                                   touchdown, failed)
        reward = sum(getattr(cfg.rewards, name) * value for name, value in terms.items()) * env_lib.CONTROL_DT
        # legged_gym's only_positive_rewards: a clipped total keeps early episodes from learning to fall.
        reward = jnp.where(failed, reward, jnp.maximum(reward, 0.0))
        air_time = jnp.where(contact, 0.0, air_time)

        # A new command every COMMAND_HOLD_TICKS, as in collection; a push every push_interval_s.
        sampler, next_command = commands_lib.command_next(info["sampler"], k_cmd, cfg.commands)
        redraw = tick % COMMAND_HOLD_TICKS == 0
        sampler = jax.tree.map(lambda new, old: jnp.where(redraw, new, old), sampler, info["sampler"])
        command = jnp.where(redraw, next_command, command)
        physics = self._maybe_push(physics, tick, k_push)

        commanded_xy = next_commanded_xy(info["commanded_xy"], info["ref_yaw"], info["command"], env_lib.CONTROL_DT)
        mine = {"controller": controller, "failure": failure, "action": action, "air_time": air_time,
                "sampler": sampler, "command": command, "tick": tick, "rng": jax.random.key_data(rng),
                "level": info["level"], "spawn_xy": info["spawn_xy"], "commanded_xy": commanded_xy, "ref_yaw": ref_yaw}
        obs = self._observe(qpos, qvel, command, action, controller, ref_yaw)
        obs = jnp.where(jnp.all(jnp.isfinite(obs)), obs, 0.0)
        # Nonzero on an episode's last tick only, so that brax's episode sums are the episode's level and
        # the distance it walked (`CURRICULUM_METRICS`).
        walked_m = jnp.where(finite, jnp.linalg.norm(qpos[:2] - info["spawn_xy"]), 0.0)
        ended = {"curriculum_level": jnp.where(done, info["level"], 0).astype(jnp.float32),
                 "walked_m": jnp.where(done, walked_m, 0.0)}
        return state.replace(pipeline_state=physics, obs=obs, reward=reward, done=done.astype(jnp.float32),
                             metrics={**state.metrics, **terms, **ended}, info={**info, **mine})

    def _maybe_push(self, physics, tick, key):
        every = int(round(self.cfg.push_interval_s / env_lib.CONTROL_DT))
        kick = jax.random.uniform(key, (2,), minval=-self.cfg.push_max_mps, maxval=self.cfg.push_max_mps)
        return self.physics.pushed_one(physics, jnp.where(tick % every == 0, kick, 0.0))

    # observation and rewards ----------------------------------------------------------------------------

    def _observe(self, qpos, qvel, command, action, controller, ref_yaw) -> jnp.ndarray:
        return learned.policy_observation(self.platform.robot, self.cfg.residual, qpos, qvel, command, action,
                                          controller.phase, ref_yaw, self.grid)

    def _feet_contact(self, qpos) -> jnp.ndarray:
        feet = feet_world(self.platform.robot.geometry, qpos)
        ground = height_at(self.grid, feet[:, :2])
        return feet[:, 2] - self.platform.robot.geometry.foot_radius - ground < 0.01

    def _knee_penetration(self, qpos) -> jnp.ndarray:
        knees = knees_world(self.platform.robot.geometry, qpos)
        return jnp.sum(knees[:, 2] - height_at(self.grid, knees[:, :2]) < self.cfg.rewards.knee_clearance)

    @staticmethod
    def _reward_names() -> tuple[str, ...]:
        return ("tracking_lin_vel", "tracking_ang_vel", "lin_vel_z", "ang_vel_xy", "torques", "action_rate",
                "feet_air_time", "collision", "termination")

    def _reward_terms(self, base, qpos, qvel, ctrl, action, last_action, command, ref_yaw, air_time, touchdown,
                      failed):
        sigma = self.cfg.rewards.tracking_sigma
        lin_vel_ref = rotate_2d(qvel[:2], -ref_yaw)  # world velocity in the reference heading (RewardScales)
        lin_error = jnp.sum(jnp.square(command[:2] - lin_vel_ref))
        yaw_error = jnp.square(command[2] - base.ang_vel_base[2])
        moving = jnp.linalg.norm(command[:2]) > 0.1
        torque = self.platform.joint_torque(ctrl, qpos, qvel)
        return {
            "tracking_lin_vel": jnp.exp(-lin_error / sigma),
            "tracking_ang_vel": jnp.exp(-yaw_error / sigma),
            "lin_vel_z": jnp.square(base.lin_vel_base[2]),
            "ang_vel_xy": jnp.sum(jnp.square(base.ang_vel_base[:2])),
            "torques": jnp.sum(jnp.square(torque)),
            "action_rate": jnp.sum(jnp.square(action - last_action)),
            "feet_air_time": jnp.sum((air_time - 0.5) * touchdown) * moving,
            "collision": self._knee_penetration(qpos).astype(jnp.float32),
            "termination": failed.astype(jnp.float32),
        }


class _Advancing(Wrapper):
    """The env stepping without restarts (`LocomotionEnv.advance`): `_RestartOnDone` restarts the batch."""

    def step(self, state: State, action: jax.Array) -> State:
        return self.env.advance(state, action)


class _RestartOnDone(Wrapper):
    """brax's `AutoResetWrapper`'s place for an env that restarts at fresh spawn points: the ended envs of a
    batch restart (`LocomotionEnv.restart`, vmapped) on the ticks where one ended, which most ticks none
    does (a restart costs as much as a step's observation), and the episode's step count (brax's
    `EpisodeWrapper`'s) starts again after `done`."""

    def __init__(self, env: Wrapper, locomotion: LocomotionEnv):
        super().__init__(env)
        self._restart = jax.vmap(locomotion.restart)

    def step(self, state: State, action: jax.Array) -> State:
        state.info.update(steps=jnp.where(state.done, jnp.zeros_like(state.info["steps"]), state.info["steps"]))
        state = self.env.step(state.replace(done=jnp.zeros_like(state.done)), action)
        return jax.lax.cond(jnp.any(state.done > 0), self._restart, lambda s: s, state)


class _SpreadVariants(Wrapper):
    """Row i of a batch (of each device's, under pmap) on physics variant i % variants (`Randomisation`)."""

    def __init__(self, env: Wrapper, variants: int):
        super().__init__(env)
        self._variants = max(variants, 1)

    def reset(self, rng: jax.Array) -> State:
        state = self.env.reset(rng)
        state.info["variant"] = jnp.arange(len(rng), dtype=jnp.int32) % self._variants
        return state


def wrap_for_training(env: LocomotionEnv, episode_length: int, action_repeat: int = 1, randomization_fn=None):
    """brax's training wrappers (`ppo.train(wrap_env_fn=...)`) for an env that restarts its own episodes."""
    if randomization_fn is not None:
        raise ValueError("LocomotionEnv randomises its physics itself (LocomotionConfig.randomisation): pass no "
                         "randomization_fn")
    batched = _SpreadVariants(VmapWrapper(_Advancing(env)), env.cfg.randomisation.variants)
    return _RestartOnDone(EpisodeWrapper(batched, episode_length, action_repeat), env)
