"""`bench collect`: closed-loop collection throughput of each backend against its engine's raw ceiling.

Everything is measured in one run on one model (the quadruped on the training world), so the ratios
compare like with like: `ceiling` is the engine stepping open-loop with nothing else (mujoco.rollout;
a jitted scan of mjx.step) through the same walk (the joint targets the closed loop applied, replayed),
`steps_per_s` the full closed loop (controller, sensors, labels, freezing), `windows_per_s` the whole
collection (simulation, windowing, sensors at window starts, writing zarr), once compiled. A ceiling of
robots standing still is reported beside it (`standing_ceiling_steps_per_s`): it is other physics, even
where its rate comes out the same.

`engine_by_tick_ratio` (MuJoCo C) is the engine stepping the same walk one tick per call, with nothing
between the calls, over the ceiling: what calling the engine every tick costs by itself, so that the rest
of the gap to `closed_loop_ratio` is the closed loop's own work between the calls.

`closed_loop_ratio` is closed-loop steps/s over the ceiling's; the target is 0.8 or more on MuJoCo C.
Ceiling and closed loop are measured in `repeats` interleaved pairs and the ratio is the median of the
pairs' ratios, with their spread: on a shared machine the speed drifts by far more than the difference
between two consecutive measurements. `closed_loop_cpu_ratio` is the same ratio per second of this
process's CPU time, which other jobs on the machine move less. `windows_per_cpu_s` is windows/s over
the cores this process may run on, the figure to scale a collection by (`hours_per_million_windows`).
"""

from __future__ import annotations

import dataclasses
import functools
import os
import tempfile

import jax
import jax.numpy as jnp
import mujoco
import mujoco.rollout
import numpy as np

from fdm_jax import parallel
from fdm_jax.data.collect import CollectArgs, collect_main
from fdm_jax.perf import timed
from fdm_jax.sim.backends import MjxBackend, host_threads
from fdm_jax.sim.env import CONTROL_DT, PHYSICS_STEPS_PER_TICK, frozen
from fdm_jax.sim.rollout import Simulator
from fdm_jax.terrain import build_world


@dataclasses.dataclass(frozen=True)
class CollectBenchConfig:
    """envs: batch size of every measurement; *_seconds: simulated time per measurement (MJX is ~100x
    slower than MuJoCo C on a CPU, so it gets less); *_repeats: interleaved ceiling / closed-loop pairs;
    collect_seconds: per env, for windows/s. platform: the scales' robot by default (`ScaleConfig.platform`);
    `quadruped` measures the learned policy's closed loop."""

    platform: str = "quadruped_scripted"
    world: str = "train"
    seed: int = 0
    envs: int = 256
    mujoco_seconds: float = 4.0
    mujoco_repeats: int = 3
    mjx_seconds: float = 0.2
    mjx_repeats: int = 1
    collect_seconds: float = 12.0


@dataclasses.dataclass(frozen=True)
class Rate:
    """Physics steps of one measurement, with the wall and process-CPU seconds they took."""

    steps: float
    wall_s: float
    cpu_s: float

    @property
    def per_s(self) -> float:
        return self.steps / self.wall_s

    @property
    def per_cpu_s(self) -> float:
        return self.steps / self.cpu_s


WALK_COMMAND = (0.6, 0.0, 0.2)  # (vx, vy, yaw rate) of every closed-loop measurement: a walk with a turn


def walk_controls(sim: Simulator, qpos: np.ndarray, qvel: np.ndarray, n_ticks: int) -> np.ndarray:
    """The joint targets [N, T, nu] the closed loop applies under WALK_COMMAND from (qpos [N, nq],
    qvel [N, nv]), tick by tick (`EnvState.last_action`; an env that froze keeps its last one)."""
    command = np.tile(np.array([WALK_COMMAND], np.float32), (len(qpos), 1))
    phys, state = sim.initial(qpos, qvel)
    controls = []
    for _ in range(n_ticks):
        phys, state = sim.host_tick(phys, state, command)
        controls.append(np.asarray(state.last_action))
    return np.stack(controls, axis=1)


def mujoco_ceiling(model: mujoco.MjModel, qpos: np.ndarray, controls: np.ndarray) -> Rate:
    """mujoco.rollout open-loop from standing poses qpos [N, nq] through controls [N, T, nu], each held for
    a tick's physics steps, in one call."""
    data = mujoco.MjData(model)
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    states = np.empty((len(qpos), mujoco.mj_stateSize(model, spec)))
    for i, q in enumerate(qpos):
        mujoco.mj_resetData(model, data)
        data.qpos[:] = q
        mujoco.mj_getState(model, data, states[i], spec)
    nthread = host_threads()
    datas = [mujoco.MjData(model) for _ in range(nthread)]
    control = np.repeat(np.asarray(controls, np.float64), PHYSICS_STEPS_PER_TICK, axis=1)
    with mujoco.rollout.Rollout(nthread=nthread) as runner:
        runner.rollout(model, datas, states, control[:, :1], nstep=1)  # thread pool warm-up
        _, wall, cpu = timed(lambda: runner.rollout(model, datas, states, control, nstep=control.shape[1]))
    return Rate(control.shape[0] * control.shape[1], wall, cpu)


def mjx_ceiling(backend: MjxBackend, qpos: np.ndarray, controls: np.ndarray):
    """A function () -> Rate of the backend's own vmapped mjx.step loop, open-loop (no controller, sensors or
    labels) through controls [N, T, nu]: the same compiled physics the env's scan runs, and nothing else.
    Compiled before it returns."""
    data = backend.init(qpos, np.zeros((len(qpos), backend.mj_model.nv)))
    run = jax.jit(lambda d, us: jax.lax.scan(lambda x, u: (backend.advance(x, u), None), d, us)[0])
    ticks = jnp.asarray(np.swapaxes(controls, 0, 1), jnp.float32)  # [T, N, nu]
    jax.block_until_ready(run(data, ticks))

    def rate() -> Rate:
        _, wall, cpu = timed(run, data, ticks)
        return Rate(ticks.shape[0] * ticks.shape[1] * PHYSICS_STEPS_PER_TICK, wall, cpu)

    return rate


def engine_by_tick(backend, qpos: np.ndarray, qvel: np.ndarray, controls: np.ndarray):
    """A function () -> Rate of MuJoCo C stepping the same walk (controls [N, T, nu]) one tick per call, as
    the closed loop calls it, with nothing between the calls: what the engine loses to being called every
    tick, apart from the work the closed loop does between the calls."""
    initial = backend.init(qpos, qvel)

    def walk():
        state = initial
        for t in range(controls.shape[1]):
            state = backend.advance(state, controls[:, t])

    def rate() -> Rate:
        _, wall, cpu = timed(walk)
        return Rate(controls.shape[0] * controls.shape[1] * PHYSICS_STEPS_PER_TICK, wall, cpu)

    return rate


def ticks_of(seconds: float) -> int:
    return max(1, int(round(seconds / CONTROL_DT)))


def closed_loop(sim: Simulator, qpos, qvel, seconds: float):
    """A function () -> Rate of the env's full closed loop under WALK_COMMAND. Compiled (one
    run, of the same length: MJX scans compile per length) before it returns.

    Counts the env-steps the engine actually ran (`steps_frozen_envs`): MJX steps every env of the batch
    each tick, MuJoCo C only the envs still live at that tick.
    """
    n_ticks = ticks_of(seconds)
    command = np.tile(np.array([WALK_COMMAND], np.float32), (len(qpos), 1))
    sim.run(qpos, qvel, lambda t: command, n_ticks)

    def rate() -> Rate:
        records, wall, cpu = timed(lambda: sim.run(qpos, qvel, lambda t: command, n_ticks))
        if sim.backend.steps_frozen_envs:
            env_ticks = len(qpos) * n_ticks
        else:
            env_ticks = int((~frozen(records["failed"], records["valid"])[:, :-1]).sum())
        return Rate(env_ticks * PHYSICS_STEPS_PER_TICK, wall, cpu)

    return rate


def ratio_summary(ceilings: list[Rate], loops: list[Rate], by_tick: list[Rate] = ()) -> dict:
    """Medians of interleaved (ceiling, closed loop) pairs, the wall ratio's spread, and the CPU ratio; with
    by_tick (the engine alone called tick by tick, measured in the same rounds) its ratio to the ceiling."""
    ratios = [loop.per_s / ceiling.per_s for ceiling, loop in zip(ceilings, loops)]
    extra = {}
    if by_tick:
        extra["engine_by_tick_ratio"] = float(np.median([e.per_s / c.per_s for c, e in zip(ceilings, by_tick)]))
    return {**extra,
        "ceiling_steps_per_s": float(np.median([c.per_s for c in ceilings])),
        "steps_per_s": float(np.median([loop.per_s for loop in loops])),
        "closed_loop_ratio": float(np.median(ratios)),
        "closed_loop_ratio_range": [float(min(ratios)), float(max(ratios))],
        "closed_loop_cpu_ratio": float(np.median([loop.per_cpu_s / c.per_cpu_s for c, loop in zip(ceilings, loops)])),
        "repeats": len(ratios),
    }


def cores() -> int:
    """The cores this process may run on: what a collection on this machine has to work with."""
    return len(os.sched_getaffinity(0))


def collect_rates(cfg: CollectBenchConfig, backend: str) -> dict:
    """windows_per_s, windows_per_cpu_s, hours_per_million_windows, collect_windows, collect_wall_s and
    collect_cpu_s (this process's CPU seconds) of the second of two identical `collect` runs into a temporary
    directory. The first traces and compiles (collect_first_wall_s), which a long collection does once."""
    with tempfile.TemporaryDirectory() as tmp:
        first, second = [
            timed(collect_main, CollectArgs(platform=cfg.platform, world=cfg.world, envs=cfg.envs,
                                            seconds=cfg.collect_seconds, backend=backend, seed=cfg.seed,
                                            out=f"{tmp}/data{k}", batch_envs=cfg.envs, progress=False))
            for k in range(2)]
    (_, first_wall, _), (summary, wall, cpu) = first, second
    windows_per_s = summary["windows"] / wall
    return {"windows_per_s": windows_per_s, "windows_per_cpu_s": windows_per_s / cores(),
            "hours_per_million_windows": 1e6 / windows_per_s / 3600, "cores": cores(),
            "collect_windows": summary["windows"], "collect_wall_s": wall, "collect_cpu_s": cpu,
            "collect_first_wall_s": first_wall}


def mjx_device_scaling(cfg: CollectBenchConfig, world, devices: int) -> list[dict]:
    """MJX closed-loop steps/s with each batch's envs split over 1, 2, ... `devices` devices
    (`fdm_jax.parallel`), each with its speedup over one device of the same measurement."""
    rows = []
    for count in parallel.device_counts(devices):
        sim = Simulator(cfg.platform, world, "mjx", mesh=parallel.device_mesh(count))
        qpos, qvel = sim.spawn(cfg.seed, cfg.envs)
        rows.append({"devices": count, "steps_per_s": closed_loop(sim, qpos, qvel, cfg.mjx_seconds)().per_s})
    return [{**row, "speedup": row["steps_per_s"] / rows[0]["steps_per_s"]} for row in rows]


def bench_collect(cfg: CollectBenchConfig = CollectBenchConfig(), devices: int = 1) -> dict:
    """Both backends and both ceilings, with ratios; with devices > 1 also MJX over 1 to `devices` devices.
    Returns {"collect": {backend: {...}, "mjx_devices": [...] where devices > 1}}."""
    world = build_world(cfg.world, cfg.seed)
    recorder = Simulator(cfg.platform, world, "mujoco")
    qpos, qvel = recorder.spawn(cfg.seed, cfg.envs)
    walk = walk_controls(recorder, qpos, qvel, ticks_of(max(cfg.mujoco_seconds, cfg.mjx_seconds)))
    standing = np.asarray(jax.vmap(recorder.platform.joint_positions)(jnp.asarray(qpos)))
    recorder.backend.close()
    results = {}
    # MJX first: a live mujoco.rollout thread pool was seen to starve XLA's CPU threads afterwards.
    for backend, seconds, repeats in (("mjx", cfg.mjx_seconds, cfg.mjx_repeats),
                                      ("mujoco", cfg.mujoco_seconds, cfg.mujoco_repeats)):
        sim = Simulator(cfg.platform, world, backend)
        controls = walk[:, :ticks_of(seconds)]
        entry = {"envs": cfg.envs}
        if backend == "mujoco":
            ceiling = functools.partial(mujoco_ceiling, sim.model, qpos, controls)
            still = np.repeat(standing[:, None], controls.shape[1], axis=1)
            entry["standing_ceiling_steps_per_s"] = mujoco_ceiling(sim.model, qpos, still).per_s
            extra = [engine_by_tick(sim.backend, qpos, qvel, controls)]
        else:
            ceiling, entry["ceiling_compile_s"], _ = timed(mjx_ceiling, sim.backend, qpos, controls)
            extra = []
        measures = [ceiling, closed_loop(sim, qpos, qvel, seconds), *extra]
        rounds = [tuple(measure() for measure in measures) for _ in range(repeats)]
        entry.update(ratio_summary(*zip(*rounds)))
        results[backend] = entry
        if backend == "mujoco":
            sim.backend.close()
    # Windows/s is measured end to end on MuJoCo C; MJX on a CPU would take an hour for the same data, so
    # its figure is its closed-loop step rate times the windows-per-physics-step yield of that run.
    results["mujoco"].update(collect_rates(cfg, "mujoco"))
    physics_steps = cfg.envs * cfg.collect_seconds / CONTROL_DT * PHYSICS_STEPS_PER_TICK
    results["mjx"]["windows_per_s"] = (results["mjx"]["steps_per_s"] * results["mujoco"]["collect_windows"]
                                       / physics_steps)
    results["mjx"]["windows_per_s_note"] = "estimated from the mujoco run's windows per physics step"
    if devices > 1:
        results["mjx_devices"] = mjx_device_scaling(cfg, world, devices)
    return {"collect": results}
