"""Navigation pooled over tile sets: a thin command line over `fdm_jax.plan.pooled`.

    python experiments/pool_navigation.py --dirs out/medium/navigation out/medium/navigation_seed1 \
        --reference heuristic_path_term --out experiments/results/medium/navigation_pooled

Rows are pooled where they ran in every directory, on different seeds; `--draws _draw1 _draw2` also pools
rows ROW_draw1, ROW_draw2 (the same tiles, another draw of the planner's samples) into ROW. Writes
OUT/pooled.json and OUT/pooled.md.
"""

from __future__ import annotations

import dataclasses
import pathlib

import tyro

from fdm_jax import configure_runtime
from fdm_jax.io import emit_json
from fdm_jax.plan.navigate import read_metrics
from fdm_jax.plan.pooled import pool, write_pooled


@dataclasses.dataclass(frozen=True)
class PoolArgs:
    dirs: tuple[pathlib.Path, ...]
    """Navigation output directories (each with the metrics.json of `navigate`), one tile set each."""
    out: pathlib.Path
    """Where pooled.json and pooled.md go."""
    reference: str = "heuristic_path_term"
    """The row every other row is compared with, episode by episode."""
    draws: tuple[str, ...] = ()
    """Row-name suffixes of other draws of a row on the same tiles, pooled into it (module docstring)."""


def main(args: PoolArgs) -> dict:
    if len(args.dirs) < 2:
        raise SystemExit("pool_navigation: give two or more --dirs (one tile set each)")
    metrics = {}
    for d in args.dirs:
        if not (d / "metrics.json").exists():
            raise SystemExit(f"pool_navigation: {d / 'metrics.json'} does not exist; run `navigate --out {d}` first")
        metrics[d] = read_metrics(d / "metrics.json")
    pooled = {"dirs": [str(d) for d in args.dirs], "draws": list(args.draws),
              **pool(metrics, args.reference, args.draws)}
    emit_json(pooled)
    print(write_pooled(args.out, pooled, "# Navigation pooled over tile sets\n\n"
                                         f"Directories: {', '.join(str(d) for d in args.dirs)}.\n\n"))
    return pooled


if __name__ == "__main__":
    configure_runtime()
    main(tyro.cli(PoolArgs))
