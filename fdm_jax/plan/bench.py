"""`bench plan`: latency of one planner call, with and without the shared observation encoding.

For each population (512, 2048) and iteration count (1, 3) it measures the jitted planner step for one
robot: the time of its first call (a cold compile, the persistent compilation cache bypassed, plus one
run) and the median wall time of a call after that (through the public `Planner`, input checks included).
The naive variant encodes the observation once per candidate; the shared one once per call.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import statistics
import time
from pathlib import Path

import jax
import jax.numpy as jnp

from fdm_jax.perf import matmul_gflops
from fdm_jax.plan.api import Planner, make_planner
from fdm_jax.plan.mppi import MPPIConfig
from fdm_jax.plan.model import PlanningModel, planning_model_from_fdm


@dataclasses.dataclass(frozen=True)
class PlanBenchConfig:
    """populations, iterations: the grid measured; calls: timed calls per case (after compiling);
    max_case_s: stop timing a case after this many seconds once 3 calls are done (the naive variant on a
    CPU takes seconds per call); seed: of the random parameters, observation and sampling keys."""

    populations: tuple[int, ...] = (512, 2048)
    iterations: tuple[int, ...] = (1, 3)
    calls: int = 20
    max_case_s: float = 20.0
    seed: int = 0


def random_fdm_model(seed: int = 0) -> PlanningModel:
    """The learned FDM's architecture (quadruped inputs) with random parameters and identity statistics.

    Weights are drawn as normal / sqrt(fan-in), biases zero, into the shapes `FDM.init` would give: the
    same computation as a trained model at a fraction of the cost of Flax's initialisers on a CPU.
    """
    from fdm_jax.models.fdm import FDM, FDMConfig, FDMNormalizer, InputSpec, example_inputs

    spec = InputSpec(proprio_dim=60)
    module = FDM(FDMConfig(), spec)
    shapes = jax.eval_shape(module.init, jax.random.key(seed), **example_inputs(spec))
    leaves, treedef = jax.tree_util.tree_flatten(shapes)

    def draw(key, leaf):
        if len(leaf.shape) < 2:
            return jnp.zeros(leaf.shape, leaf.dtype)
        fan_in = math.prod(leaf.shape[:-1])
        return jax.random.normal(key, leaf.shape, leaf.dtype) / math.sqrt(fan_in)

    @jax.jit
    def draw_all(key):
        keys = jax.random.split(key, len(leaves))
        return jax.tree_util.tree_unflatten(treedef, [draw(k, leaf) for k, leaf in zip(keys, leaves)])

    variables = draw_all(jax.random.key(seed))
    return planning_model_from_fdm(module, variables, FDMNormalizer.identity(spec.proprio_dim))


def random_observation(model: PlanningModel, key: jax.Array) -> dict:
    """Standard-normal values for every input field of `model`, one robot."""
    keys = jax.random.split(key, max(1, len(model.inputs)))
    return {name: jax.random.normal(k, shape) for k, (name, shape) in zip(keys, model.inputs.items())}


@contextlib.contextmanager
def _cold_compiles():
    """Compiles inside bypass the persistent cache, so that compile times are what a fresh machine sees."""
    previous = jax.config.jax_enable_compilation_cache
    jax.config.update("jax_enable_compilation_cache", False)
    try:
        yield
    finally:
        jax.config.update("jax_enable_compilation_cache", previous)


def _time_case(planner: Planner, observation: dict, goal: jnp.ndarray, cfg: PlanBenchConfig) -> tuple[float, float]:
    """(compile s, median call ms) of one planner."""
    key = jax.random.key(cfg.seed)
    state = planner.init()
    start = time.perf_counter()
    with _cold_compiles():
        jax.block_until_ready(planner(state, observation, goal, key))
    compile_s = time.perf_counter() - start
    times = []
    case_start = time.perf_counter()
    for call_key in jax.random.split(key, cfg.calls):
        start = time.perf_counter()
        state, command, info = planner(state, observation, goal, call_key)
        jax.block_until_ready((state, command, info))
        times.append(time.perf_counter() - start)
        if len(times) >= 3 and time.perf_counter() - case_start > cfg.max_case_s:
            break
    return compile_s, 1e3 * statistics.median(times)


def bench_plan(
    model: PlanningModel | None = None, json_path: str | Path | None = None, cfg: PlanBenchConfig = PlanBenchConfig()
) -> dict:
    """Planner latency over the population x iterations grid, shared and naive encoding.

    Args:
      model: the planning model to plan with; None: the FDM architecture with random parameters.
      json_path: also write the result there (atomically).

    Returns:
      {"plan": [{"population", "iterations", "shared_encoding", "latency_ms_median", "compile_s"}, ...],
       "model": name, "device": the accelerator's kind, "matmul_gflops": this machine's float32 matmul rate
       measured after the cases (the machine may be shared: compare latencies against it)}. compile_s is the
       first call (compile plus one run).
    """
    model = model if model is not None else random_fdm_model(cfg.seed)
    observation = random_observation(model, jax.random.key(cfg.seed + 1))
    goal = jnp.array([3.0, 0.5])
    rows = []
    for population in cfg.populations:
        for iterations in cfg.iterations:
            for shared in (True, False):
                mppi_cfg = MPPIConfig(population=population, iterations=iterations, shared_encoding=shared)
                compile_s, latency_ms = _time_case(make_planner(model, mppi_cfg), observation, goal, cfg)
                rows.append({
                    "population": population,
                    "iterations": iterations,
                    "shared_encoding": shared,
                    "latency_ms_median": round(latency_ms, 3),
                    "compile_s": round(compile_s, 3),
                })
    result = {
        "plan": rows,
        "model": model.name,
        "device": jax.devices()[0].device_kind,
        "matmul_gflops": round(matmul_gflops(), 1),
    }
    if json_path is not None:
        from fdm_jax.io import write_json_atomic

        write_json_atomic(json_path, result)
    return result
