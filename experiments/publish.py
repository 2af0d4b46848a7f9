"""Copies the small results of a long run into the repository: reports, JSON, PNGs and the trained FDM.

    python experiments/publish.py --out out/medium --to experiments/results/medium

From OUT (what experiments/comparison.py and navigation.py wrote): report/ (report.md, metrics.json,
scaling.json, stages.json, PNGs), report_union_lr/ and navigation/ (report.md, metrics.json, PNGs), and
runs/fdm as a loadable model (run.json, its logs and the best checkpoint's model item, without the
optimiser state: `fdm_jax.load_model(TO / "model")` reads it), runs/fdm_union_lr as TO/model_union_lr where
it has finished. Collections and the other runs stay where they are. Each file is written under a
temporary name and renamed; a model is staged beside its target and swapped in whole. Files already in
TO that OUT lacks stay (results added by hand, such as report_union_lr/fresh/).
"""

from __future__ import annotations

import dataclasses
import os
import pathlib
import shutil

import tyro

from fdm_jax.models.runs import SUMMARY_FILE, copy_model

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
            staged = dest.with_name(f".{dest.name}.tmp")
            shutil.copy2(path, staged)
            os.replace(staged, dest)
            copied.append(dest)
    return copied


def _replace_model(run: pathlib.Path, target: pathlib.Path) -> None:
    """target becomes the model of run, whole: copied beside it first, then swapped in by renames."""
    staging, old = target.with_name(f".{target.name}.staging"), target.with_name(f".{target.name}.old")
    for leftover in (staging, old):
        shutil.rmtree(leftover, ignore_errors=True)
    copy_model(run, staging)
    if target.exists():
        target.rename(old)
    staging.rename(target)
    shutil.rmtree(old, ignore_errors=True)


def publish(args: PublishArgs) -> None:
    parts = [part for part in args.reports if (args.out / part).is_dir()]
    if not parts:
        raise FileNotFoundError(f"--out {args.out} holds none of the reports {list(args.reports)}: name the "
                                "directory experiments/comparison.py wrote")
    copied = []
    for part in parts:
        copied += _copy_reports(args.out / part, args.to / part)
    # A run still training (no summary yet) is not published: its best checkpoint may still change.
    models = [(run, model) for run, model in MODELS if (args.out / "runs" / run / SUMMARY_FILE).exists()]
    for run, model in models:
        _replace_model(args.out / "runs" / run, args.to / model)
    size = sum(p.stat().st_size for p in args.to.rglob("*") if p.is_file())
    print(f"copied {len(copied)} report files and {', '.join(m for _, m in models)} to {args.to} "
          f"({size / 1e6:.1f} MB in all)")


if __name__ == "__main__":
    publish(tyro.cli(PublishArgs))
