"""Baselines every bench measures against in the same run: wall time, this machine's matmul rate, and the
matmul FLOPs of a jaxpr. The benches (`bench collect`, `bench train`, `bench plan`) share these and
nothing else.
"""

import time

import jax
import jax.numpy as jnp
import numpy as np
from jax.extend import core as jax_core

MATMUL_SIZE = 2048


def timed(fn, *args):
    """(fn(*args), wall seconds, this process's CPU seconds), waiting for the result's arrays. The CPU time
    is what other jobs on a shared machine move less."""
    start, cpu = time.perf_counter(), time.process_time()
    out = fn(*args)
    jax.block_until_ready(out)
    return out, time.perf_counter() - start, time.process_time() - cpu


def median_seconds(call, repeats: int) -> float:
    """Median wall time of call() (no arguments; returns arrays to wait for) after a compiling warm-up call:
    the median, because this shared machine's speed drifts by +-10 % between calls."""
    jax.block_until_ready(call())
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        jax.block_until_ready(call())
        times.append(time.perf_counter() - start)
    return float(np.median(times))


def matmul_gflops(size: int = MATMUL_SIZE, repeats: int = 7) -> float:
    """float32 [size, size] @ [size, size] GFLOP/s of this machine (through XLA, like the model)."""
    a = jax.random.normal(jax.random.key(0), (size, size), jnp.float32)
    b = jax.random.normal(jax.random.key(1), (size, size), jnp.float32)
    matmul = jax.jit(jnp.matmul)
    seconds = median_seconds(lambda: matmul(a, b), repeats)
    return 2.0 * size**3 / seconds / 1e9


def _dot_flops(eqn) -> float:
    (lhs_contract, _), _ = eqn.params["dimension_numbers"]
    lhs = eqn.invars[0].aval.shape
    out = eqn.outvars[0].aval.shape
    return 2.0 * np.prod(out, dtype=float) * np.prod([lhs[d] for d in lhs_contract], dtype=float)


def _conv_flops(eqn) -> float:
    rhs = eqn.invars[1].aval.shape  # kernel; its input-feature dim is already divided by the group count
    out = eqn.outvars[0].aval.shape
    spec = eqn.params["dimension_numbers"].rhs_spec  # (out feature, in feature, spatial...)
    per_output = np.prod([rhs[d] for d in spec[1:]], dtype=float)
    return 2.0 * np.prod(out, dtype=float) * per_output


def matmul_flops(jaxpr) -> float:
    """Multiply-add FLOPs (2 per MAC) of every dot_general and convolution in a (closed) jaxpr, with scan
    bodies counted once per step and other sub-jaxprs (pjit, custom_vjp/jvp, remat, cond branches at
    their largest) once."""
    jaxpr = getattr(jaxpr, "jaxpr", jaxpr)
    total = 0.0
    for eqn in jaxpr.eqns:
        name = eqn.primitive.name
        if name == "dot_general":
            total += _dot_flops(eqn)
        elif name == "conv_general_dilated":
            total += _conv_flops(eqn)
        elif name == "scan":
            total += eqn.params["length"] * matmul_flops(eqn.params["jaxpr"])
        elif name == "cond":
            total += max(matmul_flops(branch) for branch in eqn.params["branches"])
        else:
            total += sum(matmul_flops(sub) for sub in jax_core.jaxprs_in_params(eqn.params))
    return total
