"""`python -m fdm_jax export`: a trained run's planner step and predict as serialized `jax.export` artifacts.

The file's layout and the loader are in `fdm_jax.exported` (it runs them with JAX alone). The model's
weights are constants of the exported programs; the batch of robots (planner) and of windows (predict) is
a symbolic dimension. After writing, the command reloads the file, runs both programs on a sample and
checks them against the jitted planner and model, and prints the latency of each planner.
"""

from __future__ import annotations

import dataclasses
import functools
import io
import json
import pathlib
import statistics
import time
import zipfile

import jax
import jax.numpy as jnp
import numpy as np

from fdm_jax import exported
from fdm_jax.exported import PlannerState
from fdm_jax.io import write_bytes_atomic
from fdm_jax.models.runs import config_from_dict, config_to_dict, load_model
from fdm_jax.plan import mppi
from fdm_jax.plan.api import batched_step, make_planner
from fdm_jax.plan.model import planning_model
from fdm_jax.plan.planners import kim_mppi_config

PLATFORM_CHOICES = ("cpu", "cuda")


@dataclasses.dataclass(frozen=True)
class ExportArgs:
    """Export a trained run's planner and model for deployment (JAX alone runs them: `fdm_jax.load_exported`)."""

    run: pathlib.Path
    """Training run directory of an fdm or kim model."""
    out: pathlib.Path
    """The file to write (a zip archive; e.g. planner.fdmx)."""
    population: int | None = None
    """MPPI candidates per iteration (default: the benchmark's, 512 for fdm, 256 for kim)."""
    iterations: int | None = None
    """MPPI iterations per call (default 2)."""
    platforms: tuple[str, ...] = PLATFORM_CHOICES
    """Platforms the file runs on (cpu, cuda)."""
    check: bool = True
    """Reload the file, compare it with the jitted planner and model, and time both."""


def _specs(shapes: dict, batch) -> dict:
    return {name: jax.ShapeDtypeStruct((batch,) + tuple(shape), jnp.float32) for name, shape in shapes.items()}


def _layout(avals):
    """A tree of avals as the sidecar describes it: each array as [*shape, dtype] (a symbolic dimension by
    its name), the protocol's dataclasses as dicts of their fields."""
    def array(aval):
        return [d if isinstance(d, int) else str(d) for d in aval.shape] + [str(aval.dtype)]

    def plain(node):
        if dataclasses.is_dataclass(node):
            return {field.name: plain(getattr(node, field.name)) for field in dataclasses.fields(node)}
        if isinstance(node, dict):
            return {name: plain(value) for name, value in node.items()}
        return [plain(child) for child in node] if isinstance(node, tuple) else node

    return plain(jax.tree_util.tree_map(array, avals))


def benchmark_config(trained, population: int | None = None, iterations: int | None = None) -> mppi.MPPIConfig:
    """The MPPI config the navigation benchmark gives a trained model, with population / iterations replaced."""
    base = mppi.MPPIConfig.for_platform(trained.platform)
    cfg = base if trained.family.name == "fdm" else kim_mppi_config(base)
    return dataclasses.replace(cfg, population=population or cfg.population, iterations=iterations or cfg.iterations)


def export_run(run: pathlib.Path, out: pathlib.Path, cfg: mppi.MPPIConfig | None = None,
               platforms: tuple[str, ...] = PLATFORM_CHOICES, trained=None) -> dict:
    """Writes the export file of `run` (module docstring) and returns its sidecar. cfg: the planner's
    (default: `benchmark_config`); trained: the run's model if the caller has loaded it already."""
    bad = sorted(set(platforms) - set(PLATFORM_CHOICES))
    if bad or not platforms:
        raise ValueError(f"--platforms {list(platforms)}: choose from {', '.join(PLATFORM_CHOICES)}")
    trained = trained or load_model(run)
    cfg = cfg or benchmark_config(trained)
    model = planning_model(trained)
    batch, = jax.export.symbolic_shape("B")
    windows, = jax.export.symbolic_shape("N")
    # The weights become constants of the program; the state, observation, goal and keys are its inputs.
    step = jax.export.export(jax.jit(functools.partial(batched_step(model, cfg), model.params)), platforms=platforms)(
        PlannerState(jax.ShapeDtypeStruct((batch, cfg.horizon, 3), jnp.float32)), _specs(model.inputs, batch),
        jax.ShapeDtypeStruct((batch, 2), jnp.float32), jax.ShapeDtypeStruct((batch,), jax.random.key(0).dtype))
    predict = jax.export.export(jax.jit(trained.pure_predict()), platforms=platforms)(
        _specs(trained.input_shapes, windows))
    step_inputs = jax.tree_util.tree_unflatten(step.in_tree, step.in_avals)[0]
    state, command, info = _layout(jax.tree_util.tree_unflatten(step.out_tree, step.out_avals))
    meta = {
        "format": exported.FORMAT_VERSION,
        "run": str(run), "family": trained.family.name, "platform": trained.platform,
        "jax_version": jax.__version__, "platforms": list(platforms),
        "planner": {
            "inputs": dict(zip(("state", "observation", "goal_xy", "keys"), _layout(step_inputs))),
            "observation": {name: ["B", *shape] for name, shape in model.inputs.items()},
            "outputs": {"state": state, "command": command, "info": info},
            "mppi": config_to_dict(cfg),
            "initial_mean": np.asarray(mppi.initial_mean(cfg)).tolist(),
        },
        "predict": {"inputs": {name: ["N", *shape] for name, shape in trained.input_shapes.items()},
                    "outputs": {"future_pose": ["N", cfg.horizon, 4], "failure_prob": ["N", cfg.horizon]},
                    "dtype": "float32"},
    }
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w", zipfile.ZIP_DEFLATED) as archive:
        archive.writestr(exported.SIDECAR, json.dumps(meta, indent=2))
        archive.writestr(exported.PLANNER_FILE, bytes(step.serialize()))
        archive.writestr(exported.PREDICT_FILE, bytes(predict.serialize()))
    write_bytes_atomic(out, buffer.getvalue())
    return meta


def sample_inputs(shapes: dict, batch: int, seed: int = 0) -> dict:
    """Random float32 inputs {field: [batch, ...]} in [-1, 1], for the check."""
    rng = np.random.default_rng(seed)
    return {name: rng.uniform(-1.0, 1.0, (batch,) + tuple(shape)).astype(np.float32) for name, shape in shapes.items()}


def _median_ms(fn, calls: int = 10) -> float:
    jax.block_until_ready(fn())
    times = []
    for _ in range(calls):
        started = time.perf_counter()
        jax.block_until_ready(fn())
        times.append(1e3 * (time.perf_counter() - started))
    return statistics.median(times)


def check_export(trained, out: pathlib.Path) -> dict:
    """Runs the file and the jitted planner / model of `trained` on the same sample (3 robots, 8 windows):
    the largest command and prediction differences, and the median latency of one planner call for one
    robot, ms."""
    loaded = exported.load_exported(out)
    jitted = make_planner(trained, config_from_dict(mppi.MPPIConfig, loaded.meta["planner"]["mppi"]))
    observation = sample_inputs(loaded.inputs, 3)
    goal = np.array([[4.0, 0.0], [2.0, 1.0], [-1.0, 3.0]], np.float32)
    key = jax.random.key(0)
    commands = [planner(planner.init(batch=3), observation, goal, key)[1] for planner in (loaded, jitted)]
    windows = sample_inputs(trained.input_shapes, 8)
    pose, prob = loaded.predict(windows)
    want_pose, want_prob = trained.predict(windows)
    one = ({name: value[0] for name, value in observation.items()}, goal[0], key)
    latency = {name: _median_ms(functools.partial(planner, planner.init(), *one))
               for name, planner in (("exported_step_ms", loaded), ("jitted_step_ms", jitted))}
    return {
        "command_max_abs_diff": float(np.abs(np.asarray(commands[0]) - np.asarray(commands[1])).max()),
        "predict_max_abs_diff": float(max(np.abs(np.asarray(pose) - want_pose).max(),
                                          np.abs(np.asarray(prob) - want_prob).max())),
        **latency,
    }


def export_main(args: ExportArgs) -> dict:
    """The `export` command: writes the file, then (with --check) verifies and times it."""
    for name in ("population", "iterations"):
        value = getattr(args, name)
        if value is not None and value < 1:
            raise ValueError(f"--{name} must be a positive integer, got {value}")
    trained = load_model(args.run)  # loaded once for the export and its check
    cfg = benchmark_config(trained, args.population, args.iterations)
    meta = export_run(args.run, args.out, cfg, tuple(args.platforms), trained)
    print(f"wrote {args.out} ({args.out.stat().st_size / 1e6:.1f} MB): the {meta['family']} planner of {args.run} "
          f"for {', '.join(meta['platforms'])}, population {meta['planner']['mppi']['population']}")
    if not args.check:
        return meta
    check = check_export(trained, args.out)
    print(f"checked: commands differ from the jitted planner's by at most {check['command_max_abs_diff']:.2g}, "
          f"predictions by {check['predict_max_abs_diff']:.2g}; one call for one robot: exported "
          f"{check['exported_step_ms']:.1f} ms, jitted {check['jitted_step_ms']:.1f} ms")
    return {**meta, "check": check}
