"""Copies the small results of a long run into the repository: reports, JSON, PNGs and the trained FDM.

    python experiments/publish.py --out out/medium --to experiments/results/medium

From OUT (what experiments/comparison.py and navigation.py wrote): report/ (report.md, metrics.json,
scaling.json, stages.json, PNGs), report_union_lr/ and navigation/ (report.md, metrics.json, PNGs), and
runs/fdm as a loadable model (run.json, its logs and the best checkpoint's model item, without the
optimiser state: `fdm_jax.load_model(TO / "model")` reads it), runs/fdm_union_lr as TO/model_union_lr where
it exists. Collections and the other runs stay where they are.
"""

from __future__ import annotations

import dataclasses
import pathlib
import shutil

import tyro

from fdm_jax.models.runs import copy_model

REPORT_SUFFIXES = (".md", ".json", ".png")
# (run under OUT/runs, where its model goes under TO): the rounds model and, where trained, the union one.
MODELS = (("fdm", "model"), ("fdm_union_lr", "model_union_lr"))


@dataclasses.dataclass(frozen=True)
class PublishArgs:
    out: pathlib.Path
    """The --out of the experiments."""
    to: pathlib.Path
    """Where the results go in the repository, e.g. experiments/results/medium."""
    reports: tuple[str, ...] = ("report", "report_union_lr", "navigation")
    """Report directories under --out to copy (add others that `eval` or `navigate` wrote there)."""


def _copy_reports(source: pathlib.Path, target: pathlib.Path) -> list[pathlib.Path]:
    copied = []
    for path in sorted(source.rglob("*")):
        if path.is_file() and path.suffix in REPORT_SUFFIXES:
            dest = target / path.relative_to(source)
            dest.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(path, dest)
            copied.append(dest)
    return copied


def publish(args: PublishArgs) -> None:
    copied = []
    for part in args.reports:
        if (args.out / part).is_dir():
            copied += _copy_reports(args.out / part, args.to / part)
    models = [(run, model) for run, model in MODELS if (args.out / "runs" / run).is_dir()]
    for run, model in models:
        if (args.to / model).exists():
            shutil.rmtree(args.to / model)
        copy_model(args.out / "runs" / run, args.to / model)
    size = sum(p.stat().st_size for p in args.to.rglob("*") if p.is_file())
    print(f"copied {len(copied)} report files and {', '.join(m for _, m in models)} to {args.to} "
          f"({size / 1e6:.1f} MB in all)")


if __name__ == "__main__":
    publish(tyro.cli(PublishArgs))
