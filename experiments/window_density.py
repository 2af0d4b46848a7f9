"""Do more windows from the same rollouts help the FDM? One random-command collection, recut at several
densities (windows per env-second; `python -m fdm_jax recut`: no new simulation), ours trained on each for
the same number of optimiser steps (the epochs scaled by the window count), the last checkpoint of each
scored on a validation collection of its own seed: every density against the collection's own (0.4), with
env-clustered paired intervals. No checkpoint or setting is chosen, so the validation set is scored once.

    python experiments/window_density.py --out experiments/results/window_density

Seeds 50_000 (training rollouts) and 50_100 (validation) lie outside every scale's protocol. Writes
OUT/results.json and OUT/README.md (generated from it); collections and runs go to OUT/work (not committed).
"""

from __future__ import annotations

import dataclasses
import json
import pathlib

import tyro

from fdm_jax import configure_runtime
from fdm_jax.data import open_dataset
from fdm_jax.data.collect import CollectArgs, collect_main
from fdm_jax.data.recut import RecutArgs, recut_main
from fdm_jax.eval.report import predict_world, paired_metrics
from fdm_jax.io import write_bytes_atomic, write_json_atomic
from fdm_jax.models.runs import load_model
from fdm_jax.provenance import checkout_commit
from fdm_jax.train.cli import TrainArgs, train_main

TRAIN_SEED, VAL_SEED = 50_000, 50_100


@dataclasses.dataclass(frozen=True)
class DensityArgs:
    out: pathlib.Path = pathlib.Path("experiments/results/window_density")
    envs: int = 512
    """Training rollouts: envs x seconds on the training world."""
    seconds: float = 20.0
    val_envs: int = 128
    densities: tuple[float, ...] = (0.4, 1.0, 2.0)
    """Windows per env-second; the first is the baseline every other is compared with."""
    base_epochs: int = 16
    """Epochs at the first density; the others train for the same optimiser steps."""
    batch_size: int = 256


def _name(density: float) -> str:
    return f"{density:g}".replace(".", "p")


def main(args: DensityArgs) -> dict:
    work = args.out / "work"
    collections = {}
    for name, seed, envs in (("train", TRAIN_SEED, args.envs), ("validation", VAL_SEED, args.val_envs)):
        path = work / name
        collect_main(CollectArgs(platform="quadruped_scripted", world="train", out=path, envs=envs, seconds=args.seconds,
                                 backend="mujoco", seed=seed, batch_envs=128, resume=path.exists(), progress=False))
        collections[name] = path
    runs, windows = {}, {}
    for density in args.densities:
        data = work / f"windows_{_name(density)}"
        if not (data / "metadata.json").exists():
            recut_main(RecutArgs(data=collections["train"], out=data, windows_per_env_s=density, overwrite=True))
        windows[density] = len(open_dataset(data))
    for density in args.densities:
        epochs = max(1, round(args.base_epochs * windows[args.densities[0]] / windows[density]))
        run = work / f"run_{_name(density)}"
        train_main(TrainArgs(out=run, data=(work / f"windows_{_name(density)}",), val=(collections["validation"],),
                             epochs=epochs, batch_size=args.batch_size, seed=0, resume=run.exists(), progress=False))
        runs[density] = run
    validation = open_dataset(collections["validation"])
    base = args.densities[0]
    models = {_name(d): load_model(runs[d], which="last") for d in args.densities}
    results = predict_world(models, validation, 512, desc="validation")
    pairs = [(_name(d), _name(base)) for d in args.densities[1:]]
    rows = []
    for density in args.densities:
        last = [json.loads(line) for line in (runs[density] / "metrics.jsonl").read_text().splitlines()][-1]
        rows.append({"windows_per_env_s": density, "windows": windows[density], "epochs": last["epoch"],
                     "steps": last["step"], "final_error_m": float(results.errors[_name(density)][:, -1].mean())})
    out = {"args": {k: (str(v) if isinstance(v, pathlib.Path) else v) for k, v in dataclasses.asdict(args).items()},
           "seeds": {"train": TRAIN_SEED, "validation": VAL_SEED}, "validation_windows": len(validation),
           "commit": checkout_commit(), "rows": rows, "paired": paired_metrics(results, pairs)}
    args.out.mkdir(parents=True, exist_ok=True)
    write_json_atomic(args.out / "results.json", out)
    write_bytes_atomic(args.out / "README.md", render(json.loads((args.out / "results.json").read_text())).encode())
    return out


def _ci(interval) -> str:
    return "-" if interval is None else f"[{interval[0]:+.3f}, {interval[1]:+.3f}]"


def render(results: dict) -> str:
    """The page, from results.json alone."""
    a, rows = results["args"], results["rows"]
    base = rows[0]["windows_per_env_s"]
    lines = [
        "# Windows per env-second: more windows from the same rollouts",
        "",
        f"One random-command collection on the training world ({a['envs']} envs x {a['seconds']:g} s, seed "
        f"{results['seeds']['train']}), recut at each density (`python -m fdm_jax recut`), ours trained on each "
        f"for about the same optimiser steps (batch {a['batch_size']}; epochs scaled by the window count), the "
        f"last checkpoint of each scored on a validation collection of {results['validation_windows']} windows "
        f"({a['val_envs']} envs, seed {results['seeds']['validation']}). Commit {results['commit']}. Generated by "
        "`python experiments/window_density.py` from `results.json`. Windows start on the 0.5 s command grid, "
        "so near 2 windows per env-second a recut takes nearly every eligible start.",
        "",
        "| windows per env-s | training windows | epochs | optimiser steps | final error (m) |",
        "|---|---|---|---|---|",
        *[f"| {r['windows_per_env_s']:g} | {r['windows']:,} | {r['epochs']} | {r['steps']} | {r['final_error_m']:.3f} |"
          for r in rows],
        "",
        f"Against {base:g} windows per env-second, paired over the same validation windows (envs resampled, 95 %):",
        "",
        "| density | error difference (m), all windows | interval | non-failing windows | interval | F1 difference | interval |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in rows[1:]:
        p = results["paired"][f"{_name(r['windows_per_env_s'])}_vs_{_name(base)}"]
        nf = p["not_failing"]
        lines.append(f"| {r['windows_per_env_s']:g} | {p['error_difference_m']:+.3f} | {_ci(p['error_difference_ci95'])} | "
                     f"{nf['error_difference_m']:+.3f} | {_ci(nf['error_difference_ci95'])} | "
                     + ("-" if p["f1_difference"] is None else f"{p['f1_difference']:+.3f}")
                     + f" | {_ci(p['f1_difference_ci95'])} |")
    lines += ["", "A difference whose interval holds 0 is a tie.", ""]
    return "\n".join(lines)


if __name__ == "__main__":
    configure_runtime()
    main(tyro.cli(DensityArgs))
