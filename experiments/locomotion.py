"""The locomotion page: the scripted trot beside learned policies, every figure of
`fdm_jax.eval.locomotion` at the same seeds.

    python experiments/locomotion.py --out experiments/results/locomotion --policy runs/policy

writes OUT/results.json and OUT/README.md (generated from the JSON).
"""

from __future__ import annotations

import dataclasses
import json
import pathlib

import tyro

from fdm_jax import configure_runtime
from fdm_jax.eval.locomotion import LocomotionEvalConfig, evaluate_platform, render_page
from fdm_jax.io import write_bytes_atomic, write_json_atomic
from fdm_jax.robots.platforms import learned_platform


@dataclasses.dataclass(frozen=True)
class LocomotionPageArgs:
    out: pathlib.Path = pathlib.Path("experiments/results/locomotion")
    policy: tuple[pathlib.Path, ...] = ()
    """Directories of `train-policy` runs of the perceptive quadruped, each measured beside the trot."""


def main(args: LocomotionPageArgs) -> dict:
    cfg = LocomotionEvalConfig()
    platforms = {"quadruped_scripted": evaluate_platform("quadruped", cfg)}
    policies = {}
    for path in args.policy:
        meta = json.loads((path / "policy.json").read_text())
        name = f"quadruped_learned_{meta['total_steps'] // 1_000_000}M"
        platforms[name] = evaluate_platform(learned_platform("quadruped", path), cfg)
        policies[name] = {"total_steps": meta["total_steps"], "commit": meta["commit"], "path": str(path)}
    results = {"config": dataclasses.asdict(cfg), "platforms": platforms, "policies": policies}
    args.out.mkdir(parents=True, exist_ok=True)
    write_json_atomic(args.out / "results.json", results)
    write_bytes_atomic(args.out / "README.md", render_page(json.loads((args.out / "results.json").read_text())).encode())
    return results


if __name__ == "__main__":
    configure_runtime()
    main(tyro.cli(LocomotionPageArgs))
