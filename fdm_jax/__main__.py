"""Command line: python -m fdm_jax {collect,train,eval,navigate,bench} ... (each command's --help lists its fields)."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Literal

import tyro


@dataclasses.dataclass(frozen=True)
class BenchArgs:
    """Throughput benchmarks, each reported against a baseline measured in the same run."""

    what: tyro.conf.Positional[Literal["collect", "train", "plan"]]
    json: Path | None = None
    """Write the results to this JSON file as well."""


def _collect(args):
    from fdm_jax.data.collect import collect_main
    return collect_main(args)


def _train(args):
    from fdm_jax.train.cli import train_main
    return train_main(args)


def _eval(args):
    from fdm_jax.eval.report import eval_main
    return eval_main(args)


def _navigate(args):
    from fdm_jax.plan.navigate import navigate_main
    return navigate_main(args)


def _bench(args: BenchArgs):
    if args.what == "collect":
        from fdm_jax.sim.bench import bench_collect as run
    elif args.what == "train":
        from fdm_jax.train.bench import bench_train as run
    else:
        from fdm_jax.plan.bench import bench_plan as run
    result = run()
    print(json.dumps(result, indent=2))
    if args.json:
        from fdm_jax.io import write_json_atomic
        write_json_atomic(args.json, result)
    return result


def main() -> None:
    from absl import logging as absl_logging

    # orbax reports every read-only checkpoint open as a warning; the CLI's own summary says what matters.
    absl_logging.set_verbosity(absl_logging.ERROR)
    from fdm_jax.data.collect import CollectArgs
    from fdm_jax.eval.report import EvalArgs
    from fdm_jax.plan.navigate import NavigateArgs
    from fdm_jax.train.cli import TrainArgs

    commands = {
        "collect": (CollectArgs, _collect),
        "train": (TrainArgs, _train),
        "eval": (EvalArgs, _eval),
        "navigate": (NavigateArgs, _navigate),
        "bench": (BenchArgs, _bench),
    }
    parsed = tyro.extras.subcommand_cli_from_dict({name: cls for name, (cls, _) in commands.items()})
    for cls, run in commands.values():
        if isinstance(parsed, cls):
            run(parsed)
            return


if __name__ == "__main__":
    main()
