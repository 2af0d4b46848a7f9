"""Copies the small results of a long run into the repository: reports, JSON, PNGs and the trained FDM.

    python experiments/publish.py --out out/medium --to experiments/results/medium

From OUT (what experiments/comparison.py and navigation.py wrote): report/ (report.md, metrics.json,
scaling.json, stages.json, PNGs), navigation/ (report.md, metrics.json, PNGs) and runs/fdm as a loadable
model (run.json, its logs and the best checkpoint's model item, without the optimiser state:
`fdm_jax.load_model(TO / "model")` reads it). Collections and the other runs stay where they are.
"""

from __future__ import annotations

import dataclasses
import pathlib
import shutil

import tyro

from fdm_jax.models.runs import copy_model

REPORT_SUFFIXES = (".md", ".json", ".png")


@dataclasses.dataclass(frozen=True)
class PublishArgs:
    out: pathlib.Path
    """The --out of the experiments."""
    to: pathlib.Path
    """Where the results go in the repository, e.g. experiments/results/medium."""
    reports: tuple[str, ...] = ("report", "navigation")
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
    if (args.to / "model").exists():
        shutil.rmtree(args.to / "model")
    copy_model(args.out / "runs" / "fdm", args.to / "model")
    size = sum(p.stat().st_size for p in args.to.rglob("*") if p.is_file())
    print(f"copied {len(copied)} report files and the model to {args.to} ({size / 1e6:.1f} MB in all)")


if __name__ == "__main__":
    publish(tyro.cli(PublishArgs))
