"""Batched closed-loop rollouts: envs x control ticks, on either physics backend.

`Simulator` binds a platform, a world and a backend, and compiles the shared tick halves once. What
drives the envs is an argument: `Simulator.run` takes the command of each tick from a function
(random commands: `fdm_jax.data.commands.random_command_rollout`; a planner: `fdm_jax.plan.closed_loop`).
"""

from __future__ import annotations

import functools
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh

from fdm_jax import parallel
from fdm_jax.robots import Platform, get_platform
from fdm_jax.sim import env as env_lib
from fdm_jax.sim.backends import MjxBackend, make_backend
from fdm_jax.sim.failure import BoxColliders
from fdm_jax.sim.reality import apply_physics
from fdm_jax.sim.scene import build_model
from fdm_jax.terrain import sample_spawns
from fdm_jax.terrain.grid import World

COMMAND_HOLD_TICKS = 25  # 0.5 s at 50 Hz


def stack_records(records: list, commands: np.ndarray, episodes: list | None = None) -> dict[str, np.ndarray]:
    """[T+1] list of batched TickRecords, the [T, N, 3] commands run and the [T+1] list of [N] episode
    counters (None: one episode per env) -> dict of [N, T+1, ...] arrays.

    Record t's command is the one in force during [t, t+1) ticks; the last record repeats the last one.
    """
    stacked = jax.tree.map(lambda *xs: np.stack(xs, axis=1), *records)
    out = {name: np.asarray(getattr(stacked, name)) for name in stacked.__dataclass_fields__}
    out["command"] = np.concatenate([commands, commands[-1:]], axis=0).transpose(1, 0, 2)
    n_envs, n_records = out["failed"].shape
    out["episode"] = (np.zeros((n_envs, n_records), np.int32) if episodes is None
                      else np.stack([np.asarray(e, np.int32) for e in episodes], axis=1))
    return out


class TickFunctions:
    """The JAX halves of a tick for one platform and env config, vmapped over envs: each plain (to compose
    inside a caller's jit or scan) and compiled once (`*_jit`, for the host loop).

    Built once per (platform, config, nv) by `tick_functions`, so every Simulator of the same robot shares
    them: a new world, collection round or test reuses what an earlier one compiled (the terrain is an
    argument, so worlds of the same grid shape share the compiled code too).
    """

    def __init__(self, platform: Platform, cfg: env_lib.EnvConfig, nv: int):
        p, c = platform, cfg
        self.nv = nv
        self.reset = jax.jit(jax.vmap(lambda t, q, v: env_lib.reset(p, t, c, q, v), in_axes=(None, 0, 0)))
        self.control = jax.vmap(functools.partial(env_lib.control, p), in_axes=(None, 0, 0, 0, 0))
        self.observe = jax.vmap(lambda t, *a: env_lib.observe(p, t, c, *a), in_axes=(None, 0, 0, 0, 0, 0, 0))
        self.spawn_qpos = jax.jit(jax.vmap(lambda g, xy, yaw: env_lib.spawn_qpos(p, g, xy, yaw),
                                           in_axes=(None, 0, 0)))
        self.control_jit = jax.jit(self.control)
        self.observe_jit = jax.jit(self.observe)
        self.restarted_jit = jax.jit(self.restarted)
        self.between_ticks_jit = jax.jit(self.between_ticks)

    def restarted(self, terrain: env_lib.Terrain, state: env_lib.EnvState, episode: jnp.ndarray,
                  pool: jnp.ndarray):
        """(restart [N] bool, qpos [N, nq], qvel [N, nv], state): the envs that ended restart in the
        standing state at their next pool pose [N, K, nq]; the others keep theirs. Pure JAX."""
        restart = state.frozen
        qpos = jnp.take_along_axis(pool, (episode % pool.shape[1])[:, None, None], axis=1)[:, 0]
        qvel = jnp.zeros((qpos.shape[0], self.nv), qpos.dtype)
        fresh = self.reset(terrain, qpos, qvel)
        state = jax.tree.map(
            lambda old, new: jnp.where(restart.reshape((-1,) + (1,) * (new.ndim - 1)), new, old), state, fresh)
        return restart, qpos, qvel, state

    def between_ticks(self, terrain: env_lib.Terrain, before: env_lib.EnvState, after: env_lib.EnvState, qpos,
                      qvel, ctrl, command, episode, pool, next_command):
        """Everything between two physics calls of the host loop, as one pure function (one compiled call
        a tick instead of three): the sensor half of tick t, the respawn of the envs that ended, and the
        controller half of tick t + 1 from where each env then stands.

        before, after: as in `env.observe`; qpos [N, nq], qvel [N, nv]: the physics after tick t; ctrl [N, nu],
        command [N, 3]: what tick t applied; episode [N] int32; pool [N, K, nq] or None (no respawn);
        next_command [N, 3]: the command of tick t + 1.

        Returns (state, record, restart, restart_qpos, restart_qvel, episode, after, ctrl, active): state,
        episode and active [N] bool (~frozen) at the start of tick t + 1; record: tick t's report (before any
        respawn); restart [N] bool: the envs whose physics the host must reset to (restart_qpos [N, nq],
        restart_qvel [N, nv]); after, ctrl: `env.control`'s outputs for tick t + 1.
        """
        state = self.observe(terrain, before, after, qpos, qvel, ctrl, command)
        record = state.record
        restart = jnp.zeros(len(episode), bool)
        restart_qpos, restart_qvel = qpos, qvel
        if pool is not None:
            # Resetting every env costs as much as observing them all; most ticks nobody ends.
            restart, restart_qpos, restart_qvel, state = jax.lax.cond(
                jnp.any(state.frozen), self.restarted, lambda t, s, e, p: (restart, qpos, qvel, s),
                terrain, state, episode, pool)
            episode = episode + restart.astype(episode.dtype)
            # The host resets these envs' physics to exactly these poses (float32 values held in float64), so
            # the controller reads them here without waiting for the host.
            qpos = jnp.where(restart[:, None], restart_qpos, qpos)
            qvel = jnp.where(restart[:, None], restart_qvel, qvel)
        after, next_ctrl = self.control(terrain, state, qpos, qvel, next_command)
        return state, record, restart, restart_qpos, restart_qvel, episode, after, next_ctrl, ~state.frozen


@functools.lru_cache(maxsize=None)
def tick_functions(platform: Platform, cfg: env_lib.EnvConfig, nv: int) -> TickFunctions:
    """The shared `TickFunctions` of a platform and env config (both frozen, hashable dataclasses)."""
    return TickFunctions(platform, cfg, nv)


class Simulator:
    """Closed-loop rollouts of one platform on one world.

    `run(qpos, qvel, command_fn, n_ticks)` steps N envs for n_ticks, with command_fn(tick) -> [N, 3]
    giving the command of each tick; it returns the per-tick records as [N, T+1, ...] arrays
    (record 0 is the state before the first tick) plus `command` [N, T+1, 3], the command in force
    after each record (commands keep coming after a failure: a window's future commands stay the ones
    the robot was given), and `episode` [N, T+1] int32.

    An env that fails or leaves the world is frozen. Given a respawn pool, it starts a new episode at its
    next pool pose on the following tick instead (as IsaacLab resets an env): its failure record is the
    last of its episode, and `episode` counts the restarts of each env slot.
    """

    def __init__(self, platform: Platform | str, world: World, backend: str = "auto",
                 cfg: env_lib.EnvConfig | None = None, reality: tuple[str, ...] = (), mesh: Mesh | None = None):
        """reality: physics reality families (`fdm_jax.sim.reality`) applied to the model. mesh: MJX only,
        the envs of a run split over its devices (`fdm_jax.parallel`; a run's env count a multiple of theirs),
        the same records as on one device."""
        self.platform = get_platform(platform) if isinstance(platform, str) else platform
        self.world = world
        self.grid = world.grid()
        self.model = apply_physics(build_model(self.platform.mjcf_path, world), reality)
        self.cfg = cfg or env_lib.default_config(self.model)
        self.backend = make_backend(backend, self.model)
        if mesh is not None and mesh.size > 1 and not isinstance(self.backend, MjxBackend):
            raise ValueError(f"MuJoCo C steps every env on the host's threads, so its envs cannot be split over "
                             f"{mesh.size} devices: use --backend mjx, or split a collection into parts "
                             "(collect --part K --parts N)")
        self.mesh = mesh
        # The terrain is an argument of every compiled function, not a constant baked into it.
        self.terrain = env_lib.Terrain(self.grid, BoxColliders.from_model(self.model, "base"))
        self._fns = tick_functions(self.platform, self.cfg, self.model.nv)

    def spawn(self, seed: int, n_envs: int) -> tuple[np.ndarray, np.ndarray]:
        """Standing poses at n_envs spawn points sampled on traversable cells: qpos [N, nq], qvel [N, nv]."""
        xy, yaw = sample_spawns(self.world, np.random.default_rng(seed), n_envs)
        return self.standing(xy, yaw)

    def standing(self, xy: np.ndarray, yaw: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Standing poses at xy [N, 2] world m with yaw [N] rad: qpos [N, nq], qvel [N, nv] (at rest)."""
        qpos = self._fns.spawn_qpos(self.grid, jnp.asarray(xy, jnp.float32), jnp.asarray(yaw, jnp.float32))
        return np.asarray(qpos), np.zeros((len(qpos), self.model.nv), np.float32)

    def initial(self, qpos: np.ndarray, qvel: np.ndarray):
        """(physics, env state) of N envs at (qpos [N, nq], qvel [N, nv])."""
        state = self._fns.reset(self.terrain, jnp.asarray(qpos, jnp.float32), jnp.asarray(qvel, jnp.float32))
        return self.backend.init(qpos, qvel), state

    def tick(self, terrain: env_lib.Terrain, phys, state: env_lib.EnvState, command: jnp.ndarray):
        """One control tick of all envs, pure JAX (MJX backend; use inside jit/scan): (phys, state).

        command: [N, 3]. Frozen envs (failed or ended) keep their physics and state.
        """
        after, ctrl = self._fns.control(terrain, state, phys.qpos, phys.qvel, command)
        new_phys = self.backend.advance(phys, ctrl)
        new_state = self._fns.observe(terrain, state, after, new_phys.qpos, new_phys.qvel, ctrl, command)
        return self.backend.select(state.frozen, phys, new_phys), new_state

    def _host_qpos_qvel(self, phys) -> tuple[np.ndarray, np.ndarray]:
        """(qpos [N, nq], qvel [N, nv]) float32 of the host physics, as the JAX halves of a tick read them."""
        return tuple(np.asarray(a, np.float32) for a in self.backend.qpos_qvel(phys))

    def host_tick(self, phys, state: env_lib.EnvState, command) -> tuple:
        """The same tick with the physics on the host (MuJoCo C backend): (phys, state)."""
        command = np.asarray(command, np.float32)
        after, ctrl = self._fns.control_jit(self.terrain, state, *self._host_qpos_qvel(phys), command)
        new_phys = self.backend.advance(phys, np.asarray(ctrl), active=~np.asarray(state.frozen))
        return new_phys, self._fns.observe_jit(self.terrain, state, after, *self._host_qpos_qvel(new_phys), ctrl, command)

    def spawn_pool(self, seed: int, n_envs: int, per_env: int) -> np.ndarray:
        """Standing poses [N, per_env, nq] at spawn points sampled on traversable cells: where each env
        slot restarts (its k-th restart at pose k % per_env)."""
        qpos, _ = self.spawn(seed, n_envs * per_env)
        return qpos.reshape(n_envs, per_env, -1)

    def respawn(self, terrain: env_lib.Terrain, phys, state: env_lib.EnvState, episode: jnp.ndarray,
                pool: jnp.ndarray):
        """Envs that ended start a new episode at their next pool pose [N, K, nq]: (phys, state, episode).

        Pure JAX on the MJX backend (use inside jit/scan); MuJoCo C resets the envs' host state.
        """
        restart, qpos, qvel, state = self._fns.restarted_jit(terrain, state, episode, pool)
        return self.backend.respawn(phys, restart, qpos, qvel), state, episode + restart.astype(episode.dtype)

    def run(self, qpos: np.ndarray, qvel: np.ndarray, command_fn: Callable[[int], np.ndarray],
            n_ticks: int, progress: Callable[[int], None] | None = None,
            respawn: np.ndarray | None = None) -> dict[str, np.ndarray]:
        """respawn: pool [N, K, nq] of restart poses (`spawn_pool`), or None to keep ended envs frozen."""
        commands = np.stack([command_fn(t) for t in range(n_ticks)]).astype(np.float32)  # [T, N, 3]
        phys, state = self.initial(qpos, qvel)
        episode = jnp.zeros(len(qpos), jnp.int32)
        pool = None if respawn is None else jnp.asarray(respawn, jnp.float32)
        run = self._run_mjx if isinstance(self.backend, MjxBackend) else self._run_host
        records, episodes = run(phys, state, episode, pool, commands, progress)
        return stack_records([jax.tree.map(np.asarray, state.record)] + records, commands,
                             [np.asarray(episode)] + episodes)

    def _run_host(self, phys, state, episode, pool, commands, progress) -> tuple[list, list]:
        """The MuJoCo C loop of `run`: physics on the host, the JAX work between two physics calls in one
        compiled call (`TickFunctions.between_ticks`). Returns the [T] records and [T] episode counters after
        each tick."""
        fns = self._fns
        records, episodes = [], []
        after, ctrl = fns.control_jit(self.terrain, state, *self._host_qpos_qvel(phys), commands[0])
        active = ~np.asarray(state.frozen)
        for t in range(len(commands)):
            phys = self.backend.advance(phys, np.asarray(ctrl), active=active)
            next_command = commands[min(t + 1, len(commands) - 1)]  # the last tick's is never applied
            state, record, restart, restart_qpos, restart_qvel, next_episode, after, ctrl, active = \
                fns.between_ticks_jit(self.terrain, state, after, *self._host_qpos_qvel(phys), ctrl, commands[t],
                                      episode, pool, next_command)
            records.append(record)
            episodes.append(np.asarray(episode))
            restart, active, episode = np.asarray(restart), np.asarray(active), next_episode
            if restart.any():
                phys = self.backend.respawn(phys, restart, restart_qpos, restart_qvel)
            if progress:
                progress(t + 1)
        return records, episodes

    def _run_mjx(self, phys, state, episode, pool, commands, progress) -> tuple[list, list]:
        """The MJX loop of `run`: compiled scans of MJX_CHUNK_TICKS ticks (envs split over `self.mesh`)."""
        records, episodes = [], []
        if self.mesh is not None:
            parallel.check_divisible(len(episode), self.mesh, "a run's env count")
            envs = parallel.batch_sharding(self.mesh)
            phys, state, episode, pool = jax.device_put((phys, state, episode, pool), envs)
            commands = jax.device_put(commands, parallel.batch_sharding(self.mesh, axis=1))
        for done in range(0, len(commands), self.MJX_CHUNK_TICKS):
            (phys, state, episode), (recs, eps) = self._scan_mjx(
                self._terrain_on_mesh, phys, state, episode, pool, commands[done:done + self.MJX_CHUNK_TICKS])
            recs = jax.tree.map(np.asarray, recs)
            records.extend(jax.tree.map(lambda x, i=i: x[i], recs) for i in range(len(recs.yaw)))
            episodes.extend(np.asarray(eps))
            if progress:
                progress(min(done + self.MJX_CHUNK_TICKS, len(commands)))
        return records, episodes

    # Ticks per compiled MJX scan: long enough to amortise dispatch, short enough for a progress bar.
    MJX_CHUNK_TICKS = 250

    @functools.cached_property
    def _terrain_on_mesh(self) -> env_lib.Terrain:
        """The terrain on every device of the mesh (where there is one)."""
        return self.terrain if self.mesh is None else jax.device_put(self.terrain, parallel.replicated(self.mesh))

    @functools.cached_property
    def _scan_mjx(self):
        def rollout(terrain, phys, state, episode, pool, commands):
            def tick(carry, command):
                phys, state, episode = carry
                phys, state = self.tick(terrain, phys, state, command)
                out = (state.record, episode)
                if pool is not None:
                    phys, state, episode = jax.lax.cond(
                        jnp.any(state.frozen), lambda c: self.respawn(terrain, *c, pool), lambda c: c,
                        (phys, state, episode))
                return (phys, state, episode), out
            return jax.lax.scan(tick, (phys, state, episode), commands)

        return jax.jit(rollout)
