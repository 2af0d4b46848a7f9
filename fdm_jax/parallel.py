"""Data parallelism: one mesh axis over devices (and processes), splitting the env axis of an MJX collection
and the batch axis of training.

The programs stay the one-device programs. Inputs are placed with `NamedSharding`s and `jit` partitions the
computation: for training, XLA inserts the all-reduce that makes each device's gradient the global batch's
(the loss is a mean over the whole batch). Random draws do not depend on the sharding
(`jax_threefry_partitionable`, on by default), so a sharded run computes what a one-device run does, up to
the order of floating-point sums.

Several processes (hosts) join one mesh after `initialize_distributed()`: every process then runs the same
program on the same global batch indices and places only the rows its own devices hold
(`local_rows`, `global_batch`).
"""

from __future__ import annotations

import os
from collections.abc import Mapping

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

AXIS = "batch"

# Read by `initialize_distributed` (JAX_COORDINATOR_ADDRESS is jax's own name; the other two follow it).
COORDINATOR_VAR, PROCESSES_VAR, PROCESS_ID_VAR = "JAX_COORDINATOR_ADDRESS", "JAX_NUM_PROCESSES", "JAX_PROCESS_ID"


def use_cpu_devices(count: int) -> None:
    """Splits the host CPU into `count` JAX devices (to run or test the sharded paths without accelerators).
    Must be called before JAX creates its CPU client, i.e. before the first computation."""
    try:
        jax.config.update("jax_num_cpu_devices", count)
    except RuntimeError as err:  # the CPU client exists already
        raise RuntimeError(f"cannot give this process {count} CPU devices: JAX has already started ({err}); "
                           f"set XLA_FLAGS=--xla_force_host_platform_device_count={count} before starting "
                           "Python instead") from err


def device_mesh(devices: int | None = None) -> Mesh:
    """A one-axis mesh (`AXIS`) over the first `devices` of `jax.devices()` (every process's; None: all)."""
    available = jax.devices()
    devices = len(available) if devices is None else devices
    if not 1 <= devices <= len(available):
        raise ValueError(
            f"--devices {devices}: this run sees {len(available)} {available[0].platform} device(s); give 1 to "
            f"{len(available)} (on a CPU, XLA_FLAGS=--xla_force_host_platform_device_count={max(devices, 1)} "
            "splits the host into that many devices)")
    return Mesh(np.array(available[:devices]), (AXIS,))


def device_counts(n: int) -> list[int]:
    """The device counts a scaling bench measures: 1, 2, 4, ... below n, and n."""
    counts = [1 << k for k in range(max(n, 1).bit_length()) if 1 << k < n]
    return counts + [n]


def batch_sharding(mesh: Mesh, axis: int = 0) -> NamedSharding:
    """Arrays split along `axis` over the mesh."""
    return NamedSharding(mesh, PartitionSpec(*([None] * axis), AXIS))


def replicated(mesh: Mesh) -> NamedSharding:
    return NamedSharding(mesh, PartitionSpec())


def check_divisible(n: int, mesh: Mesh, what: str) -> None:
    """Raises ValueError unless `n` (named `what`, e.g. "--batch-size") splits evenly over the mesh."""
    if n % mesh.size:
        raise ValueError(f"{what} {n} does not split over {mesh.size} devices: make it a multiple of {mesh.size}")


def local_rows(n: int, mesh: Mesh) -> slice:
    """The rows of an [n, ...] batch split over `mesh` that this process's devices hold (all of them in a
    single process): the rows each process reads and places."""
    check_divisible(n, mesh, "a batch of")
    starts = [index[0] for index in batch_sharding(mesh).addressable_devices_indices_map((n,)).values()]
    first = min(s.start or 0 for s in starts)
    return slice(first, first + n * len(starts) // mesh.size)


def global_batch(tree, mesh: Mesh, n: int, axis: int = 0):
    """A global batch of n rows split along `axis` over `mesh`, from this process's rows (`local_rows`) of
    every array in `tree` (numpy or JAX arrays with n // processes rows along `axis`)."""
    def place(x):
        x = np.asarray(x)
        shape = x.shape[:axis] + (n,) + x.shape[axis + 1:]
        return jax.make_array_from_process_local_data(batch_sharding(mesh, axis), x, shape)

    return jax.tree.map(place, tree)


def replicate(tree, mesh: Mesh):
    """Every array of `tree` (the same values in every process) copied to every device of the mesh. Typed
    PRNG keys are left alone: jit moves them where they are needed."""
    sharding = replicated(mesh)

    def place(x):
        if hasattr(x, "dtype") and jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key):
            return x
        x = np.asarray(x)
        return jax.make_array_from_callback(x.shape, sharding, lambda index: x[index])

    return jax.tree.map(place, tree)


def is_main_process() -> bool:
    """Whether this process writes the files of a run (logs, run.json): the first of a multi-process run."""
    return jax.process_index() == 0


def initialize_distributed(environ: Mapping[str, str] = os.environ) -> bool:
    """Joins this process to a multi-process run when the environment describes one, before any computation;
    returns whether it did.

    Either JAX_COORDINATOR_ADDRESS (host:port of process 0), JAX_NUM_PROCESSES and JAX_PROCESS_ID are set,
    or a SLURM job step runs more than one task (SLURM_NTASKS > 1), where JAX reads all three from SLURM.
    On CPUs the processes' collectives run over gloo.
    """
    explicit = [name for name in (COORDINATOR_VAR, PROCESSES_VAR, PROCESS_ID_VAR) if environ.get(name)]
    slurm = int(environ.get("SLURM_NTASKS", "1") or 1) > 1
    if not explicit and not slurm:
        return False
    if explicit and len(explicit) < 3:
        missing = sorted({COORDINATOR_VAR, PROCESSES_VAR, PROCESS_ID_VAR} - set(explicit))
        raise ValueError(f"a multi-process run needs {COORDINATOR_VAR}, {PROCESSES_VAR} and {PROCESS_ID_VAR}; "
                         f"{', '.join(missing)} not set")
    jax.config.update("jax_cpu_collectives_implementation", "gloo")
    if explicit:
        try:
            processes, process_id = int(environ[PROCESSES_VAR]), int(environ[PROCESS_ID_VAR])
        except ValueError as err:
            raise ValueError(f"{PROCESSES_VAR} and {PROCESS_ID_VAR} must be integers ({err})") from err
        jax.distributed.initialize(environ[COORDINATOR_VAR], processes, process_id)
    else:
        jax.distributed.initialize()
    return True
