"""Physics backends behind one interface: advance a batch of envs by one control tick.

Both hold a batched physics state and expose its (qpos, qvel); everything else (controller,
sensors, labels) is shared JAX code in `env`.

- `MjxBackend`: pure JAX (`vmap` of `mjx.step`), so a whole rollout jit-compiles into one scan;
  the path for accelerators.
- `MujocoBackend`: MuJoCo C through `mujoco.rollout` with a persistent thread pool, called once per
  tick for all envs; on a CPU it runs 50-100x faster than MJX on hfield scenes.
"""

from __future__ import annotations

import contextlib
import io
import os
import threading

import jax
import jax.numpy as jnp
import mujoco
import mujoco.rollout
import numpy as np

from fdm_jax.sim.env import PHYSICS_STEPS_PER_TICK

# mujoco-mjx prints a notice on import when its optional warp backend is not installed; fdm_jax does not use
# warp, so that notice is dropped and anything else the import prints passes through.
_WARP_NOTICES = ("Failed to import warp: No module named 'warp'",
                 "Failed to import mujoco_warp: No module named 'warp'")


def _import_mjx():
    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        from mujoco import mjx
    for line in printed.getvalue().splitlines():
        if line not in _WARP_NOTICES:
            print(line)
    return mjx


mjx = _import_mjx()

BACKEND_NAMES = ("auto", "mjx", "mujoco")
# The model fields domain randomisation draws (`fdm_jax.locomotion.env.randomised_models`); on MJX a
# variant is the shared model with these replaced.
RANDOMISED_FIELDS = ("geom_friction", "body_mass")


def resolve_backend(name: str) -> str:
    """'auto' -> 'mjx' where an accelerator is present, 'mujoco' on a CPU."""
    if name not in BACKEND_NAMES:
        raise ValueError(f"unknown backend {name!r}; choose one of {', '.join(BACKEND_NAMES)}")
    if name == "auto":
        return "mujoco" if jax.default_backend() == "cpu" else "mjx"
    return name


class MjxBackend:
    """Batched mjx.Data; `advance` is a pure function, safe inside jit and scan."""

    name = "mjx"
    steps_frozen_envs = True  # a jitted batch steps every env; the env masks frozen ones afterwards

    def __init__(self, model: mujoco.MjModel, variants: tuple[mujoco.MjModel, ...] = ()):
        """variants: models that differ from `model` in geom friction and body masses only (domain
        randomisation); `advance_one(..., variant=v)` steps with variants[v]."""
        self.mj_model = model
        self.model = mjx.put_model(model)
        # [V, ...] the randomised fields of every variant; the rest of the model (the height field
        # included) is shared, so variants cost no copies of it.
        self._variant_fields = {name: jnp.stack([jnp.asarray(getattr(v, name), getattr(self.model, name).dtype)
                                                 for v in variants])
                                for name in RANDOMISED_FIELDS} if variants else None

        self._init = jax.jit(jax.vmap(self.init_one))

    def init_one(self, qpos: jnp.ndarray, qvel: jnp.ndarray) -> mjx.Data:
        """One env: qpos [nq], qvel [nv] -> mjx.Data with kinematics computed (pure, safe inside jit)."""
        return mjx.forward(self.model, mjx.make_data(self.model).replace(qpos=qpos, qvel=qvel))

    def init(self, qpos: jnp.ndarray, qvel: jnp.ndarray) -> mjx.Data:
        """qpos [N, nq], qvel [N, nv] -> batched mjx.Data with kinematics computed."""
        return self._init(jnp.asarray(qpos, jnp.float32), jnp.asarray(qvel, jnp.float32))

    def advance_one(self, data: mjx.Data, ctrl: jnp.ndarray, variant: jnp.ndarray | None = None) -> mjx.Data:
        """One env: ctrl [nu] held for PHYSICS_STEPS_PER_TICK steps, on the model variant [] int (None: the
        model itself; so also when no variants were given)."""
        model = self.model
        if variant is not None and self._variant_fields is not None:
            model = model.replace(**{name: field[variant] for name, field in self._variant_fields.items()})
        data = data.replace(ctrl=ctrl)
        return jax.lax.fori_loop(0, PHYSICS_STEPS_PER_TICK, lambda _, x: mjx.step(model, x), data)

    def advance(self, data: mjx.Data, ctrl: jnp.ndarray) -> mjx.Data:
        """ctrl [N, nu] held for PHYSICS_STEPS_PER_TICK steps."""
        return jax.vmap(self.advance_one)(data, ctrl)

    @staticmethod
    def qpos_qvel(data: mjx.Data):
        """(qpos, qvel) of a batch, or of one env."""
        return data.qpos, data.qvel

    @staticmethod
    def pushed_one(data: mjx.Data, lin_vel_xy: jnp.ndarray) -> mjx.Data:
        """One env's data with lin_vel_xy [2] (m/s, world) added to the base's velocity."""
        return data.replace(qvel=data.qvel.at[0:2].add(lin_vel_xy))

    @staticmethod
    def select(keep: jnp.ndarray, old: mjx.Data, new: mjx.Data) -> mjx.Data:
        """Per env: old where keep [N] else new (frozen envs stop moving)."""
        return jax.tree.map(
            lambda o, n: jnp.where(keep.reshape((-1,) + (1,) * (n.ndim - 1)), o, n), old, new)

    def respawn(self, data: mjx.Data, restart: jnp.ndarray, qpos: jnp.ndarray, qvel: jnp.ndarray) -> mjx.Data:
        """Envs where restart [N] start afresh at (qpos [N, nq], qvel [N, nv]); pure, safe inside jit."""
        return self.select(~restart, data, self.init(qpos, qvel))


def host_threads(limit: int = 8) -> int:
    """Threads for MuJoCo C rollouts: the cores this process may run on, at most `limit` (a batch of a few
    hundred envs gains little beyond that)."""
    return max(1, min(len(os.sched_getaffinity(0)), limit))


class MujocoBackend:
    """Batched MuJoCo C state vectors [N, nstate] (mjSTATE_FULLPHYSICS), advanced on the host."""

    name = "mujoco"
    steps_frozen_envs = False  # `advance(..., active=)` skips them
    _SPEC = mujoco.mjtState.mjSTATE_FULLPHYSICS

    def __init__(self, model: mujoco.MjModel, nthread: int | None = None):
        self.mj_model = model
        self._nthread = nthread or host_threads()
        self._runner = mujoco.rollout.Rollout(nthread=self._nthread)
        self._datas = [mujoco.MjData(model) for _ in range(self._nthread)]
        self._nstate = mujoco.mj_stateSize(model, self._SPEC)
        # FULLPHYSICS is laid out as [time, qpos, qvel, act, ...].
        self._qpos = slice(1, 1 + model.nq)
        self._qvel = slice(1 + model.nq, 1 + model.nq + model.nv)
        data = mujoco.MjData(model)
        self._reset_state = np.empty(self._nstate)
        mujoco.mj_getState(model, data, self._reset_state, self._SPEC)

    def close(self):
        self._runner.close()

    def init(self, qpos: np.ndarray, qvel: np.ndarray) -> np.ndarray:
        """qpos [N, nq], qvel [N, nv] -> state [N, nstate] float64: the model's reset state at those. Nothing
        else in a FULLPHYSICS state follows from qpos and qvel, so there is nothing to compute."""
        states = np.tile(self._reset_state, (len(qpos), 1))
        states[:, self._qpos], states[:, self._qvel] = qpos, qvel
        return states

    def advance(self, state: np.ndarray, ctrl: np.ndarray, active: np.ndarray | None = None) -> np.ndarray:
        """ctrl [N, nu] held for PHYSICS_STEPS_PER_TICK steps; returns the new state [N, nstate].

        active [N] bool: only these envs are stepped, the others keep their state. Collection freezes an
        env at its first failure and most envs on the training world fail early, so this is most of the
        physics a collection would otherwise spend on envs whose labels no longer change.
        """
        if active is None:
            active = np.ones(len(state), bool)
        new = state.copy()
        if active.any():
            control = np.asarray(ctrl, np.float64)[active, None, :]
            out, _ = self._runner.rollout(
                self.mj_model, self._datas, state[active], control, nstep=PHYSICS_STEPS_PER_TICK)
            new[active] = out[:, -1]
        return new

    def qpos_qvel(self, state: np.ndarray):
        return state[:, self._qpos], state[:, self._qvel]

    def pushed(self, state: np.ndarray, lin_vel_world: np.ndarray) -> np.ndarray:
        """The states with lin_vel_world [N, 3] (m/s, world frame) added to the base's velocity (the free
        joint's first three qvel entries)."""
        new = state.copy()
        new[:, self._qvel.start:self._qvel.start + 3] += lin_vel_world
        return new

    def respawn(self, state: np.ndarray, restart: np.ndarray, qpos: np.ndarray, qvel: np.ndarray) -> np.ndarray:
        """Envs where restart [N] start afresh at (qpos [N, nq], qvel [N, nv]); the others keep their state."""
        idx = np.flatnonzero(np.asarray(restart))
        new = state.copy()
        if idx.size:
            new[idx] = self.init(np.asarray(qpos)[idx], np.asarray(qvel)[idx])
        return new


class HostTick:
    """One control tick of MuJoCo C as a JAX function: a `jax.pure_callback` over the whole batch.

    Unlike `MujocoBackend`, whose state lives on the host between calls, the state here is a JAX array, so
    the tick composes with `jit`, `vmap` and `scan` like `MjxBackend`'s: under `vmap` the callback is called
    once with the batch (``vmap_method="broadcast_all"``) and steps every env on the thread pool. The state
    is float32 (the JAX default): each tick rounds it, so trajectories match `MujocoBackend`'s float64 ones
    to float32 precision only. That is what policy training needs; collection keeps `MujocoBackend`.
    """

    _SPEC = mujoco.mjtState.mjSTATE_FULLPHYSICS

    def __init__(self, model: mujoco.MjModel, nthread: int | None = None,
                 variants: tuple[mujoco.MjModel, ...] = ()):
        """variants: models that differ from `model` in parameters only (friction, masses); an env steps with
        the variant `advance_one` is given."""
        self.mj_model = model
        self._variants = tuple(variants)
        nthread = nthread or host_threads()
        self._runner = mujoco.rollout.Rollout(nthread=nthread)
        self._datas = [mujoco.MjData(model) for _ in range(nthread)]
        # Under pmap each device calls back on its own thread, and the thread pool and its MjData are shared.
        self._lock = threading.Lock()
        self.nstate = mujoco.mj_stateSize(model, self._SPEC)
        # FULLPHYSICS is laid out as [time, qpos, qvel, act, ...]; a fresh state's other entries are zero.
        self._tail = self.nstate - 1 - model.nq - model.nv

    def close(self):
        self._runner.close()

    def init_one(self, qpos: jnp.ndarray, qvel: jnp.ndarray) -> jnp.ndarray:
        """One env: qpos [nq], qvel [nv] -> state [nstate] at time 0 (pure JAX)."""
        return jnp.concatenate([jnp.zeros(1), qpos, qvel, jnp.zeros(self._tail)]).astype(jnp.float32)

    def qpos_qvel(self, state: jnp.ndarray):
        nq, nv = self.mj_model.nq, self.mj_model.nv
        return state[..., 1:1 + nq], state[..., 1 + nq:1 + nq + nv]

    def pushed_one(self, state: jnp.ndarray, lin_vel_xy: jnp.ndarray) -> jnp.ndarray:
        """One env's state with lin_vel_xy [2] (m/s, world) added to the base's velocity."""
        start = 1 + self.mj_model.nq
        return state.at[start:start + 2].add(lin_vel_xy)

    def _host(self, state: np.ndarray, ctrl: np.ndarray, variant: np.ndarray | None = None) -> np.ndarray:
        batch = state.shape[:-1]
        flat = np.asarray(state, np.float64).reshape(-1, self.nstate)
        control = np.asarray(ctrl, np.float64).reshape(len(flat), 1, -1)
        models = self.mj_model
        if variant is not None:
            models = [self._variants[v] for v in np.broadcast_to(np.asarray(variant), batch).ravel()]
        with self._lock:
            out, _ = self._runner.rollout(models, self._datas, flat, control, nstep=PHYSICS_STEPS_PER_TICK)
        return out[:, -1].reshape(batch + (self.nstate,)).astype(np.float32)

    def advance_one(self, state: jnp.ndarray, ctrl: jnp.ndarray, variant: jnp.ndarray | None = None) -> jnp.ndarray:
        """One env (callers vmap): state [nstate], ctrl [nu] held for PHYSICS_STEPS_PER_TICK steps, on the
        model variant [] int (None: the model itself; so also when no variants were given)."""
        shape = jax.ShapeDtypeStruct(state.shape, jnp.float32)
        if variant is None or not self._variants:
            return jax.pure_callback(self._host, shape, state, ctrl.astype(jnp.float32), vmap_method="broadcast_all")
        return jax.pure_callback(self._host, shape, state, ctrl.astype(jnp.float32),
                                 jnp.asarray(variant, jnp.int32), vmap_method="broadcast_all")


def make_backend(name: str, model: mujoco.MjModel):
    name = resolve_backend(name)
    return MjxBackend(model) if name == "mjx" else MujocoBackend(model)
