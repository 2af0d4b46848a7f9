"""The locomotion page: the scripted gaits beside learned policies, every figure of
`fdm_jax.eval.locomotion` at the same seeds.

    python experiments/locomotion.py --out experiments/results/locomotion --policy runs/policy

writes OUT/results.json and OUT/README.md (generated from the JSON). A platform already in OUT/results.json
under the same evaluation config (a policy: from the same directory, after the same steps) is kept, not
measured again, so that adding a policy measures only it; each entry records the commit that measured it
(after a change to the robot or its controller, measure with --fresh).
"""

from __future__ import annotations

import dataclasses
import json
import pathlib

import tyro

from fdm_jax import configure_runtime
from fdm_jax.eval.locomotion import LocomotionEvalConfig, evaluate_platform, render_page
from fdm_jax.io import write_bytes_atomic, write_json_atomic
from fdm_jax.provenance import checkout_commit
from fdm_jax.robots.platforms import learned_platform


@dataclasses.dataclass(frozen=True)
class LocomotionPageArgs:
    out: pathlib.Path = pathlib.Path("experiments/results/locomotion")
    policy: tuple[pathlib.Path, ...] = ()
    """Directories of `train-policy` runs (or their chunks) of either learned platform, each measured beside
    its scripted gait (`SCRIPTED_GAITS`)."""
    fresh: bool = False
    """Measure every platform again, even those OUT/results.json holds."""


def _earlier(out: pathlib.Path, config: dict, fresh: bool) -> dict:
    """The platform entries of OUT/results.json measured under `config` ({} when fresh or none)."""
    path = out / "results.json"
    if fresh or not path.exists():
        return {}
    results = json.loads(path.read_text())
    return results["platforms"] if results["config"] == config else {}


# The scripted gait under each learned platform's residual policy, what its figures are paired with.
SCRIPTED_GAITS = {"quadruped": "quadruped_scripted", "quadruped_quiet": "quadruped_quiet"}


def _same_policy(measured: dict, wanted: dict) -> bool:
    """Whether an entry measured the wanted policy: the same run directory after the same steps at the same
    commit (what else an entry records follows from those)."""
    return all(measured.get(key) == wanted[key] for key in ("total_steps", "commit", "path"))


def main(args: LocomotionPageArgs) -> dict:
    cfg, commit = LocomotionEvalConfig(), checkout_commit()
    config = json.loads(json.dumps(dataclasses.asdict(cfg)))
    earlier = _earlier(args.out, config, args.fresh)
    platforms = {"quadruped_scripted": earlier.get("quadruped_scripted")}
    policies = {}
    for path in args.policy:
        meta = json.loads((path / "policy.json").read_text())
        platform = meta["train_config"]["env"]["platform"]
        name = f"{platform}_learned_{meta['total_steps'] // 1_000_000}M"
        policies[name] = {"total_steps": meta["total_steps"], "commit": meta["commit"], "path": str(path),
                          "platform": platform, "baseline": SCRIPTED_GAITS[platform]}
        platforms.setdefault(SCRIPTED_GAITS[platform], earlier.get(SCRIPTED_GAITS[platform]))
        kept = earlier.get(name)
        platforms[name] = kept if kept is not None and _same_policy(kept["policy"], policies[name]) else None
    for name, entry in platforms.items():
        if entry is None:
            policy = policies.get(name)
            platform = name if policy is None else learned_platform(policy["platform"], policy["path"])
            platforms[name] = {**evaluate_platform(platform, cfg), "measured_at": commit,
                               **({"policy": policy} if policy is not None else {})}
    results = {"config": config, "platforms": platforms, "policies": policies}
    args.out.mkdir(parents=True, exist_ok=True)
    write_json_atomic(args.out / "results.json", results)
    write_bytes_atomic(args.out / "README.md", render_page(json.loads((args.out / "results.json").read_text())).encode())
    return results


if __name__ == "__main__":
    configure_runtime()
    main(tyro.cli(LocomotionPageArgs))
