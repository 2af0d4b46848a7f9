"""`bench collect`: closed-loop collection throughput of each backend against its engine's raw ceiling.

Everything is measured in one run on one model (the quadruped on the training world), so the ratios
compare like with like: `ceiling` is the engine stepping open-loop with nothing else (mujoco.rollout;
a jitted scan of mjx.step), `steps_per_s` the full closed loop (controller, sensors, labels, freezing),
`windows_per_s` the whole collection (simulation, windowing, sensors at window starts, writing zarr).
"""

from __future__ import annotations

import dataclasses
import tempfile
import time

import jax
import jax.numpy as jnp
import mujoco
import mujoco.rollout
import numpy as np

from fdm_jax.data.collect import CollectArgs, collect_main
from fdm_jax.perf import timed
from fdm_jax.sim.backends import MjxBackend, host_threads
from fdm_jax.sim.env import CONTROL_DT, PHYSICS_STEPS_PER_TICK, frozen
from fdm_jax.sim.rollout import Simulator
from fdm_jax.terrain import build_world


@dataclasses.dataclass(frozen=True)
class CollectBenchConfig:
    """envs: batch size of every measurement; *_seconds: simulated time per measurement (MJX is ~100x
    slower than MuJoCo C on a CPU, so it gets less); collect_seconds: per env, for windows/s."""

    platform: str = "quadruped"
    world: str = "train"
    seed: int = 0
    envs: int = 256
    mujoco_seconds: float = 4.0
    mjx_seconds: float = 0.2
    collect_seconds: float = 12.0


def mujoco_ceiling(model: mujoco.MjModel, qpos: np.ndarray, ctrl: np.ndarray, n_steps: int) -> float:
    """Physics steps/s of mujoco.rollout, open-loop, from standing poses qpos [N, nq] with ctrl [N, nu]."""
    data = mujoco.MjData(model)
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    states = np.empty((len(qpos), mujoco.mj_stateSize(model, spec)))
    for i, q in enumerate(qpos):
        mujoco.mj_resetData(model, data)
        data.qpos[:] = q
        mujoco.mj_getState(model, data, states[i], spec)
    nthread = host_threads()
    datas = [mujoco.MjData(model) for _ in range(nthread)]
    control = np.repeat(ctrl[:, None, :], n_steps, axis=1)
    with mujoco.rollout.Rollout(nthread=nthread) as runner:
        runner.rollout(model, datas, states, control[:, :1], nstep=1)  # thread pool warm-up
        _, seconds = timed(lambda: runner.rollout(model, datas, states, control, nstep=n_steps))
    return len(qpos) * n_steps / seconds


def mjx_ceiling(backend: MjxBackend, qpos: np.ndarray, ctrl: np.ndarray, n_steps: int) -> tuple[float, float]:
    """(physics steps/s, compile s) of the backend's own vmapped mjx.step loop, open-loop (no controller,
    sensors or labels): the same compiled physics the env's scan runs, and nothing else."""
    data = backend.init(qpos, np.zeros((len(qpos), backend.mj_model.nv)))
    n_ticks = max(1, n_steps // PHYSICS_STEPS_PER_TICK)
    run = jax.jit(lambda d, u: jax.lax.scan(lambda x, _: (backend.advance(x, u), None), d, None, length=n_ticks)[0])
    ctrl = jnp.asarray(ctrl, jnp.float32)
    _, compile_s = timed(run, data, ctrl)
    _, seconds = timed(run, data, ctrl)
    return len(qpos) * n_ticks * PHYSICS_STEPS_PER_TICK / seconds, compile_s


def closed_loop_steps_per_s(sim: Simulator, qpos, qvel, seconds: float) -> float:
    """Physics steps/s of the env's full closed loop under a constant walking command, after a warm-up.

    Counts the env-steps the engine actually ran (`steps_frozen_envs`): MJX steps every env of the batch
    each tick, MuJoCo C only the envs still live at that tick.
    """
    n_ticks = max(1, int(round(seconds / CONTROL_DT)))
    command = np.tile(np.array([[0.6, 0.0, 0.2]], np.float32), (len(qpos), 1))
    sim.run(qpos, qvel, lambda t: command, n_ticks)  # compile (same length: MJX scans compile per length)
    records, wall = timed(lambda: sim.run(qpos, qvel, lambda t: command, n_ticks))
    if sim.backend.steps_frozen_envs:
        env_ticks = len(qpos) * n_ticks
    else:
        env_ticks = int((~frozen(records["failed"], records["valid"])[:, :-1]).sum())
    return env_ticks * PHYSICS_STEPS_PER_TICK / wall


def collect_windows_per_s(cfg: CollectBenchConfig, backend: str) -> tuple[float, int, float]:
    """(windows/s, windows, wall s) of a real `collect` run into a temporary directory."""
    with tempfile.TemporaryDirectory() as tmp:
        args = CollectArgs(platform=cfg.platform, world=cfg.world, envs=cfg.envs, seconds=cfg.collect_seconds,
                           backend=backend, seed=cfg.seed, out=f"{tmp}/data", batch_envs=cfg.envs,
                           progress=False)
        start = time.perf_counter()
        summary = collect_main(args)
        wall = time.perf_counter() - start
    return summary["windows"] / wall, summary["windows"], wall


def bench_collect(cfg: CollectBenchConfig = CollectBenchConfig()) -> dict:
    """Both backends and both ceilings, with ratios. Returns {"collect": {backend: {...}}}."""
    world = build_world(cfg.world, cfg.seed)
    results = {}
    # MJX first: a live mujoco.rollout thread pool was seen to starve XLA's CPU threads afterwards.
    for backend, seconds in (("mjx", cfg.mjx_seconds), ("mujoco", cfg.mujoco_seconds)):
        sim = Simulator(cfg.platform, world, backend)
        qpos, qvel = sim.spawn(cfg.seed, cfg.envs)
        standing = np.asarray(jax.vmap(sim.platform.joint_positions)(jnp.asarray(qpos)))
        n_steps = int(round(seconds / sim.model.opt.timestep))
        entry = {"envs": cfg.envs}
        if backend == "mujoco":
            entry["ceiling_steps_per_s"] = mujoco_ceiling(sim.model, qpos, standing, n_steps)
        else:
            entry["ceiling_steps_per_s"], entry["ceiling_compile_s"] = mjx_ceiling(sim.backend, qpos, standing, n_steps)
        entry["steps_per_s"] = closed_loop_steps_per_s(sim, qpos, qvel, seconds)
        entry["ratio_to_ceiling"] = entry["steps_per_s"] / entry["ceiling_steps_per_s"]
        results[backend] = entry
        if backend == "mujoco":
            sim.backend.close()
    # Windows/s is measured end to end on MuJoCo C; MJX on a CPU would take an hour for the same data, so
    # its figure is its closed-loop step rate times the windows-per-physics-step yield of that run.
    wps, windows, wall = collect_windows_per_s(cfg, "mujoco")
    physics_steps = cfg.envs * cfg.collect_seconds / CONTROL_DT * PHYSICS_STEPS_PER_TICK
    results["mujoco"].update(windows_per_s=wps, collect_windows=windows, collect_wall_s=wall)
    results["mjx"]["windows_per_s"] = results["mjx"]["steps_per_s"] * windows / physics_steps
    results["mjx"]["windows_per_s_note"] = "estimated from the mujoco run's windows per physics step"
    return {"collect": results}
