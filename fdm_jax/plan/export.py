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
from typing import Literal

import jax
import jax.numpy as jnp
import numpy as np

from fdm_jax import exported
from fdm_jax.exported import PlannerState
from fdm_jax.io import OutFile, write_bytes_atomic
from fdm_jax.configs import config_from_dict, config_to_dict
from fdm_jax.models.runs import THRESHOLD_FILE, load_model, read_failure_threshold
from fdm_jax.plan import mppi
from fdm_jax.plan.api import batched_step, make_planner
from fdm_jax.plan.model import planning_model
from fdm_jax.plan.planners import learned_mppi_config, planning_config
from fdm_jax.sim import env as env_lib

PLATFORM_CHOICES = ("cpu", "cuda")


@dataclasses.dataclass(frozen=True)
class ExportArgs:
    """Export a trained run's planner and model for deployment (JAX alone runs them: `fdm_jax.load_exported`).

    The planning settings default to the navigation benchmark's recommended row (experiments/results/medium):
    a per-step goal term of weight 1, replanning at 2 Hz and the run's validation-fitted failure threshold.
    The paper's settings (terminal-only goal term, threshold 0.5) stall near the goal.
    """

    run: pathlib.Path
    """Training run directory of an fdm or kim model."""
    out: OutFile
    """The file to write (a zip archive; e.g. planner.fdmx); checked before any work."""
    path_weight: float = 1.0
    """Cost per metre of the mean distance to the goal over all steps, beside the terminal term (>= 0; 0 is
    the paper's terminal-only goal term)."""
    risk_threshold: float | None = None
    """A candidate is risky if any step's failure probability exceeds this, in [0, 1) (default: see
    --fitted-threshold); replaces the fitted threshold."""
    fitted_threshold: bool = True
    """Take the risk threshold from the run's failure threshold fitted on its validation set
    (RUN/failure_threshold.json, written by `python -m fdm_jax threshold`) where it has one, else the
    paper's 0.5; --no-fitted-threshold: 0.5."""
    unsafe_plan: Literal[mppi.UNSAFE_PLAN_CHOICES] = "execute"
    """Where the plan to execute is one the model rates risky: execute it (the paper's), stop, or execute the
    least risky candidate (`MPPIConfig.unsafe_plan`)."""
    population: int | None = None
    """MPPI candidates per iteration, at least 4 (more than the 3 risk neighbours; default: the benchmark's,
    512 for fdm, 256 for kim)."""
    iterations: int | None = None
    """MPPI iterations per call, at least 1 (default 2)."""
    replan_ticks: int = 25
    """Control ticks (20 ms) between planning calls, at least 1 (25: 2 Hz). The planner does not replan by
    itself: the caller calls it at this rate, which export.json records (planner.settings.replan_hz)."""
    platforms: tuple[Literal[PLATFORM_CHOICES], ...] = PLATFORM_CHOICES
    """Platforms the file runs on (cpu, cuda)."""
    check: bool = True
    """Reload the file, compare it with the jitted planner and model, and time both."""


def check_args(args: ExportArgs) -> None:
    """Raises ValueError naming the first bad planning setting."""
    for name in ("population", "iterations", "replan_ticks"):
        value = getattr(args, name)
        if value is not None and value < 1:
            raise ValueError(f"--{name.replace('_', '-')} must be a positive integer, got {value}")
    if not args.path_weight >= 0.0:
        raise ValueError(f"--path-weight must be a cost >= 0, got {args.path_weight}")
    if args.risk_threshold is not None and not 0.0 <= args.risk_threshold < 1.0:
        raise ValueError(f"--risk-threshold must be a probability in [0, 1), got {args.risk_threshold}")


def recorded_settings(cfg: mppi.MPPIConfig, replan_ticks: int, risk_threshold_from: str) -> dict:
    """export.json's planner.settings: cfg's planning settings, where its risk threshold came from, and the
    rate the caller calls the planner at (replan_ticks of 20 ms; replan_hz)."""
    return {"population": cfg.population, "iterations": cfg.iterations, "path_weight": cfg.rewards.path_weight,
            "risk_threshold": cfg.rewards.risk_threshold, "risk_threshold_from": risk_threshold_from,
            "unsafe_plan": cfg.unsafe_plan, "replan_ticks": replan_ticks,
            "replan_hz": 1.0 / (replan_ticks * env_lib.CONTROL_DT)}


def export_config(args: ExportArgs, trained) -> tuple[mppi.MPPIConfig, dict]:
    """The planner of `export` with these arguments for the run's model `trained`, and the settings its
    export.json records (`recorded_settings`); args as `check_args` passes them."""
    threshold, source = args.risk_threshold, "--risk-threshold"
    if threshold is None and args.fitted_threshold:
        threshold, source = read_failure_threshold(args.run), f"the run's {THRESHOLD_FILE}"
    cfg = planning_config(learned_mppi_config(trained.family.name, trained.platform), population=args.population,
                          iterations=args.iterations, unsafe_plan=args.unsafe_plan, path_weight=args.path_weight,
                          risk_threshold=threshold)
    return cfg, recorded_settings(cfg, args.replan_ticks, "the paper's" if threshold is None else source)


def describe_settings(settings: dict) -> str:
    """One line of `recorded_settings` for the log."""
    return (f"population {settings['population']} x {settings['iterations']} iterations, path weight "
            f"{settings['path_weight']:g}, risk threshold {settings['risk_threshold']:.3g} "
            f"({settings['risk_threshold_from']}), unsafe plans: {settings['unsafe_plan']}; call it at "
            f"{settings['replan_hz']:.3g} Hz")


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


def export_run(run: pathlib.Path, out: pathlib.Path, cfg: mppi.MPPIConfig | None = None,
               platforms: tuple[str, ...] = PLATFORM_CHOICES, trained=None, settings: dict | None = None) -> dict:
    """Writes the export file of `run` (module docstring) and returns its sidecar. cfg, settings: the planner
    and what the sidecar records of it (`export_config`; default: those of `ExportArgs`' defaults; a cfg
    alone records its own settings at ExportArgs' replanning rate); trained: the run's model if the caller
    has loaded it already."""
    bad = sorted(set(platforms) - set(PLATFORM_CHOICES))
    if bad or not platforms:
        raise ValueError(f"--platforms {list(platforms)}: choose from {', '.join(PLATFORM_CHOICES)}")
    trained = trained or load_model(run)
    if cfg is None:
        cfg, settings = export_config(ExportArgs(run=run, out=out), trained)
    settings = settings or recorded_settings(cfg, ExportArgs.replan_ticks, "the MPPI config")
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
            "settings": settings,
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
    check_args(args)  # before the model loads
    trained = load_model(args.run)  # loaded once for the export and its check
    cfg, settings = export_config(args, trained)
    meta = export_run(args.run, args.out, cfg, tuple(args.platforms), trained, settings)
    print(f"wrote {args.out} ({args.out.stat().st_size / 1e6:.1f} MB): the {meta['family']} planner of {args.run} "
          f"for {', '.join(meta['platforms'])}: {describe_settings(settings)}")
    if not args.check:
        return meta
    check = check_export(trained, args.out)
    print(f"checked: commands differ from the jitted planner's by at most {check['command_max_abs_diff']:.2g}, "
          f"predictions by {check['predict_max_abs_diff']:.2g}; one call for one robot: exported "
          f"{check['exported_step_ms']:.1f} ms, jitted {check['jitted_step_ms']:.1f} ms")
    return {**meta, "check": check}
