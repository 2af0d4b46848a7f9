"""Command line: python -m fdm_jax {collect,recut,import-bag,train,ensemble,eval,threshold,train-policy,navigate,reproduce,view,export,bench} ... (each command's --help lists its fields).

Each command imports only the layers it needs (`docs/architecture.md`): `navigate`, `eval` and `collect`
run without the training package.
"""

from __future__ import annotations

import _thread
import dataclasses
import importlib
import importlib.metadata
import sys
from typing import Literal

import tyro

from fdm_jax import configure_runtime
from fdm_jax.cli_parse import UsageError, parse, print_help
from fdm_jax.io import OutFile

PROG = "python -m fdm_jax"


@dataclasses.dataclass(frozen=True)
class BenchArgs:
    """Throughput benchmarks, each reported against a baseline measured in the same run."""

    what: tyro.conf.Positional[Literal["collect", "train", "plan"]]
    """collect (simulation and collection), train (the FDM's train step) or plan (one MPPI call)."""
    json: OutFile | None = None
    """Write the results to this JSON file as well."""
    devices: int = 1
    """collect, train: also measure with the envs (MJX) or the batch split over 1, 2, 4, ... N devices, in
    the same run; on a CPU the host is split into N devices for it."""


def _collect(args):
    from fdm_jax.data.collect import collect_main
    from fdm_jax.plan.driven import collection_rollout
    return collect_main(args, rollout_for=collection_rollout)


def _recut(args):
    from fdm_jax.data.recut import recut_main
    return recut_main(args)


def _import_bag(args):
    from fdm_jax.data.bags import import_bag_main
    return import_bag_main(args)


def _train(args):
    from fdm_jax.train.cli import train_main
    return train_main(args)


def _ensemble(args):
    from fdm_jax.models.runs import ensemble_main
    return ensemble_main(args)


def _eval(args):
    from fdm_jax.eval.report import eval_main, refuse_existing_report
    refuse_existing_report(args)
    return eval_main(args)


def _threshold(args):
    from fdm_jax.eval.threshold import threshold_main
    return threshold_main(args)


def _navigate(args):
    from fdm_jax.plan.navigate import navigate_main
    return navigate_main(args)


def _reproduce(args):
    from fdm_jax.pipeline.reproduce import reproduce_main
    return reproduce_main(args)


def _train_policy(args):
    from fdm_jax.locomotion.train import train_policy_main
    return train_policy_main(args)


def _view(args):
    from fdm_jax.eval.view import view_main
    return view_main(args)


def _export(args):
    from fdm_jax.plan.export import export_main
    return export_main(args)


_BENCHES = {"collect": "fdm_jax.data.bench:bench_collect", "train": "fdm_jax.train.bench:bench_train",
            "plan": "fdm_jax.plan.bench:bench_plan"}


def _bench(args: BenchArgs):
    from fdm_jax import parallel
    from fdm_jax.io import emit_json

    if args.devices < 1 or (args.devices > 1 and args.what == "plan"):
        raise ValueError(f"--devices {args.devices}: give at least 1, and more only for bench collect or train "
                         "(a planner call plans for one robot)")
    if args.devices == 1:
        result = _load(_BENCHES[args.what])()
    else:
        parallel.use_cpu_devices(args.devices)  # before the bench computes anything; accelerators keep theirs
        result = _load(_BENCHES[args.what])(devices=args.devices)
    emit_json(result, args.json)
    return result


# name: (its arguments' dataclass as "module:attribute", runner, one line of help)
COMMANDS = {
    "collect": ("fdm_jax.data.collect:CollectArgs", _collect, "simulate robots on a world and store training windows"),
    "recut": ("fdm_jax.data.recut:RecutArgs", _recut,
              "new windows (another density or seed) from a collection's trajectories, without simulating"),
    "import-bag": ("fdm_jax.data.bags:ImportBagArgs", _import_bag,
                   "a logged robot's ROS bag (odometry, commands, joints, elevation map) as training windows"),
    "train": ("fdm_jax.train.cli:TrainArgs", _train, "train a forward dynamics model (fdm, kim, ablations)"),
    "ensemble": ("fdm_jax.models.runs:EnsembleArgs", _ensemble,
                 "combine trained runs (e.g. training seeds) into one run predicting their mean"),
    "eval": ("fdm_jax.eval.report:EvalArgs", _eval, "compare trained models and baselines on test sets"),
    "threshold": ("fdm_jax.eval.threshold:ThresholdArgs", _threshold,
                  "fit a run's failure threshold (best F1) on a validation set"),
    "train-policy": ("fdm_jax.locomotion.train:TrainPolicyArgs", _train_policy,
                     "train a locomotion policy with brax's PPO on our terrain"),
    "navigate": ("fdm_jax.plan.navigate:NavigateArgs", _navigate, "closed-loop navigation benchmark of a planner"),
    "view": ("fdm_jax.eval.view:ViewArgs", _view, "a rerun recording (.rrd) of a world, robot paths and candidates"),
    "export": ("fdm_jax.plan.export:ExportArgs", _export, "a trained run's planner and model as jax.export files"),
    "reproduce": ("fdm_jax.pipeline.reproduce:ReproduceArgs", _reproduce,
                  "every result of a scale: collect, train, tune, score once, write the results page"),
    "bench": (f"{__name__}:BenchArgs", _bench, "throughput benchmarks against same-run baselines"),
}


def _load(target: str):
    module, attribute = target.split(":")
    return getattr(importlib.import_module(module), attribute)


# What a user can cause: a bad flag value, a missing or foreign file, a run or dataset that does not fit.
# These print one line and exit 2; anything else is a bug and keeps its traceback. --debug keeps it always.
USER_ERRORS = (ValueError, FileExistsError, FileNotFoundError, NotADirectoryError, IsADirectoryError)


def usage() -> str:
    lines = [f"usage: {PROG} [--debug] COMMAND [--help | ARGS]", f"       {PROG} --version", "", "commands:"]
    width = max(map(len, COMMANDS)) + 2
    lines += [f"  {name:<{width}}{text}" for name, (_, _, text) in COMMANDS.items()]
    return "\n".join(lines)


def redeliver_interrupts(unraisable, default=sys.unraisablehook) -> None:
    """`sys.unraisablehook`: a Ctrl-C that lands inside a garbage-collection callback (jax registers one)
    is printed and dropped by Python, and the command would run on to its end; deliver it again instead."""
    if isinstance(unraisable.exc_value, KeyboardInterrupt):
        _thread.interrupt_main()
    else:
        default(unraisable)


def _top_level(argv: list[str]) -> None:
    """Answers a call without a command: --help, --version, else the usage and exit code 2."""
    if argv[:1] in (["-h"], ["--help"]):
        print(usage())
    elif argv[:1] == ["--version"]:
        print(f"fdm_jax {importlib.metadata.version('fdm_jax')}")
    else:
        print(usage() + ("" if not argv else f"\n\n{PROG}: unknown command {argv[0]!r}"), file=sys.stderr)
        raise SystemExit(2)


def main(argv: list[str] | None = None) -> None:
    argv = list(sys.argv[1:] if argv is None else argv)
    debug = "--debug" in argv[:1]
    argv = argv[1:] if debug else argv
    if not argv or argv[0] not in COMMANDS:
        _top_level(argv)
        return
    command, flags = argv[0], argv[1:]
    target, run, text = COMMANDS[command]

    def parsed():
        return parse(_load(target), flags, prog=f"{PROG} {command}", description=text)

    if flags in (["-h"], ["--help"]):
        print_help(command, parsed)
        return
    from absl import logging as absl_logging

    configure_runtime()  # before the command's modules load: --help alone skips it, needing no jax
    try:
        args = parsed()
    except UsageError as err:
        if debug:
            raise
        print(f"{PROG} {command}: error: {err}", file=sys.stderr)
        raise SystemExit(2) from None
    # orbax reports every read-only checkpoint open as a warning; the CLI's own summary says what matters.
    absl_logging.set_verbosity(absl_logging.ERROR)
    sys.unraisablehook = redeliver_interrupts
    try:
        from fdm_jax.parallel import initialize_distributed
        initialize_distributed()  # a no-op unless the environment describes a multi-process run
        run(args)
    except KeyboardInterrupt:
        if debug:
            raise
        print(f"{PROG} {command}: interrupted; what was finished is kept (collect and train continue with "
              "--resume)", file=sys.stderr)
        raise SystemExit(130) from None
    except USER_ERRORS as err:
        if debug:
            raise
        print(f"{PROG} {command}: error: {err}\n(rerun with `{PROG} --debug {command} ...` for the traceback)",
              file=sys.stderr)
        raise SystemExit(2) from None


if __name__ == "__main__":
    main()
