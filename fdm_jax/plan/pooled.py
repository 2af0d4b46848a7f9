"""Navigation rows pooled over tile sets and draws of the planner's samples: each row's success, failure and
time-out rates with intervals, and its paired differences to a reference row on the same tiles.

A tile set is one `navigate --seed S --episodes N` call (32 episodes give intervals of about +-16 points;
pooling four sets halves that). The paired differences compare two planners tile by tile, so the tiles'
own difficulty cancels; their 95 % bootstrap intervals resample tiles. Draws (`navigate --sampling-seed`:
the same tiles, another draw of the planner's samples) of a row are averaged per tile, since draws on one
tile are not independent.
"""

from __future__ import annotations

import dataclasses
import pathlib

import numpy as np

from fdm_jax.io import write_bytes_atomic, write_json_atomic
from fdm_jax.stats import bootstrap_interval, wilson_interval


@dataclasses.dataclass(frozen=True)
class Episodes:
    """Pooled outcomes of one row on n tiles, d draws each (d = 1 without --draws): success [n, d] bool,
    failed [n, d] bool, seeds (one per tile set)."""

    success: np.ndarray
    failed: np.ndarray
    seeds: tuple[int, ...]
    tiles: tuple[tuple, ...]  # (seed, kind, param) per tile: which tile each outcome is on

    @property
    def draws(self) -> int:
        return self.success.shape[1]


def tile_set(metrics: dict, path: pathlib.Path, world: str, row: str) -> Episodes:
    run = metrics["runs"][world][row]
    n = len(run["success"])
    if len(run["failed"]) != n or len(run["kinds"]) != n:
        raise ValueError(f"{path}: runs.{world}.{row} has {n} successes, {len(run['failed'])} failure flags and "
                         f"{len(run['kinds'])} tile kinds; rerun that row with `navigate`")
    tiles = tuple((run["seed"], kind, round(param, 6)) for kind, param in zip(run["kinds"], run["params"]))
    return Episodes(np.asarray(run["success"], bool)[:, None], np.asarray(run["failed"], bool)[:, None],
                    (run["seed"],), tiles)


def with_draws(row: Episodes, draws: list[Episodes], name: str) -> Episodes:
    """A row's outcomes with those of its other draws on the same tiles beside them ([n, 1 + len(draws)])."""
    for draw in draws:
        if draw.tiles != row.tiles:
            raise ValueError(f"a draw of row {name} ran on other tiles (seeds {draw.seeds}); draws differ only in "
                             "--sampling-seed")
    return Episodes(np.concatenate([row.success] + [d.success for d in draws], axis=1),
                    np.concatenate([row.failed] + [d.failed for d in draws], axis=1), row.seeds, row.tiles)


def pool_row(sets: list[Episodes], row: str) -> Episodes:
    """One row's tile sets concatenated; the same seed twice would count the same tiles twice."""
    seeds = tuple(s for e in sets for s in e.seeds)
    if len(set(seeds)) != len(seeds):
        raise ValueError(f"row {row}: tile-set seeds {seeds} repeat; pool directories of different --seed")
    return Episodes(np.concatenate([e.success for e in sets]), np.concatenate([e.failed for e in sets]), seeds,
                    tuple(t for e in sets for t in e.tiles))


def summarize(episodes: Episodes) -> dict:
    """Pooled success rate with its 95 % interval (Wilson for one draw, else a bootstrap over tiles), failure
    and time-out rates."""
    n, ok = episodes.success.size, int(episodes.success.sum())
    per_tile = episodes.success.mean(axis=1)
    interval = (wilson_interval(ok, n) if episodes.draws == 1 else
                bootstrap_interval(len(per_tile), lambda idx: float(per_tile[idx].mean())))
    return {"seeds": list(episodes.seeds), "episodes": n, "draws": episodes.draws, "successes": ok,
            "success_rate": ok / n, "success_ci95": interval, "failure_rate": float(episodes.failed.mean()),
            "timeout_rate": float((~episodes.success & ~episodes.failed).mean())}


def paired_difference(row: Episodes, reference: Episodes, row_name: str, reference_name: str) -> dict:
    """Success of ``row`` minus that of ``reference`` on the same tiles (each tile's mean over its draws),
    with a 95 % bootstrap interval over tiles, the tiles where one of the two did better (wins: ``row``,
    losses: ``reference``), and the same difference for failures."""
    if row.tiles != reference.tiles:
        raise ValueError(f"rows {row_name} and {reference_name} ran on different tiles (seeds {row.seeds} and "
                         f"{reference.seeds}); a paired difference needs the same episodes")
    diff = row.success.mean(axis=1) - reference.success.mean(axis=1)
    failed = row.failed.mean(axis=1) - reference.failed.mean(axis=1)
    return {"difference": float(diff.mean()),
            "ci95": bootstrap_interval(len(diff), lambda idx: float(diff[idx].mean())),
            "wins": int((diff > 0).sum()), "losses": int((diff < 0).sum()),
            "failure_difference": float(failed.mean()),
            "failure_ci95": bootstrap_interval(len(failed), lambda idx: float(failed[idx].mean()))}


def pool(metrics_by_dir: dict[pathlib.Path, dict], reference: str, draws: tuple[str, ...] = ()) -> dict:
    """{"reference": reference, "worlds": {world: {row: summarize(...) with "vs_reference"}}} over the rows
    every directory has, each with those of its `draws` every directory has too; a reference row that no
    world has is an error."""
    pooled = {}
    worlds = set.intersection(*(set(m["runs"]) for m in metrics_by_dir.values()))
    for world in sorted(worlds):
        rows = set.intersection(*(set(m["runs"][world]) for m in metrics_by_dir.values()))
        episodes = {row: pool_row([tile_set(m, p, world, row) for p, m in metrics_by_dir.items()], row)
                    for row in sorted(rows)}
        for row in [r for r in episodes if not r.endswith(draws)]:
            others = [episodes.pop(row + suffix) for suffix in draws if row + suffix in episodes]
            if others:
                episodes[row] = with_draws(episodes[row], others, row)
        pooled[world] = {}
        for row, e in episodes.items():
            pooled[world][row] = summarize(e)
            if reference in episodes and row != reference:
                pooled[world][row]["vs_reference"] = paired_difference(e, episodes[reference], row, reference)
    if not any(reference in rows for rows in pooled.values()):
        common = sorted({row for rows in pooled.values() for row in rows})
        raise ValueError(f"reference row {reference!r} is not among the rows every directory has: "
                         f"{', '.join(common) or 'none'}; pass one of them as --reference")
    return {"reference": reference, "worlds": pooled}


def _pct(value: float) -> str:
    return f"{100 * value:.1f}"


def _points(difference: float, interval: list[float]) -> str:
    return f"{100 * difference:+.1f} [{100 * interval[0]:+.1f}, {100 * interval[1]:+.1f}]"


def pooled_table(pooled: dict) -> str:
    """The pooled rows as markdown."""
    ref = pooled["reference"]
    lines = [f"| world | row | tile sets (seeds) | episodes (draws per tile) | success (%) [95 %: Wilson, one "
             f"draw; bootstrap over tiles, more] | failed (%) | timed out (%) | success minus {ref} (points) [95 % "
             f"bootstrap] | tiles better for this row / for {ref} | failed minus {ref} (points) [95 % bootstrap] |",
             "|---" * 10 + "|"]
    for world, rows in pooled["worlds"].items():
        for row, s in rows.items():
            lo, hi = s["success_ci95"]
            vs = s.get("vs_reference")
            diff = "-" if vs is None else _points(vs["difference"], vs["ci95"])
            wins = "-" if vs is None else f"{vs['wins']} / {vs['losses']}"
            failed = "-" if vs is None else _points(vs["failure_difference"], vs["failure_ci95"])
            lines.append(f"| {world} | {row} | {', '.join(map(str, s['seeds']))} | {s['episodes']} ({s['draws']}) | "
                         f"{_pct(s['success_rate'])} [{_pct(lo)}, {_pct(hi)}] | {_pct(s['failure_rate'])} | "
                         f"{_pct(s['timeout_rate'])} | {diff} | {wins} | {failed} |")
    return "\n".join(lines)


def write_pooled(out: pathlib.Path, pooled: dict, header: str) -> str:
    """OUT/pooled.json and OUT/pooled.md (header, then the table); returns the table."""
    out.mkdir(parents=True, exist_ok=True)
    write_json_atomic(out / "pooled.json", pooled)
    table = pooled_table(pooled)
    write_bytes_atomic(out / "pooled.md", (header + table + "\n").encode())
    return table
