"""How predictable is the robot at all: the error floor no model can beat for our platform and gait.

    python experiments/predictability.py --worlds plane 2d 2d3d 3d --envs 64 [--starts-s 6 11 16] \\
        [--push-mps 1e-3] [--run RUN] [--json FILE]

Per world, robots are rolled out as the training data is; at each window start every env's full state is
cloned into twins, one pushed by --push-mps along its heading, and both run the window's 5 s under the same
commands (`fdm_jax.eval.floor`). The report gives the twins' final distance where neither fails and how
often their failure labels disagree, with constant velocity's final error on the same windows beside it
and, with --run, the trained model's; each with its ratio to the floor.
"""

from __future__ import annotations

import dataclasses

import tyro

from fdm_jax import configure_runtime
from fdm_jax.eval.floor import FloorConfig, floor_metrics, twin_windows
from fdm_jax.io import emit_json
from fdm_jax.models.const_vel import ConstantVelocityModel
from fdm_jax.terrain import WORLD_NAMES

# The demo's test sets use seed + 1000 + world index; the floor uses its own seeds, one per world name, so
# that a world is the same whichever others are measured with it.
SEED_OFFSET = 2_000


def world_seed(seed: int, world: str) -> int:
    """The seed of world `world`'s terrain and rollout."""
    if world not in WORLD_NAMES:
        raise ValueError(f"unknown world {world!r}; valid names: {', '.join(WORLD_NAMES)}")
    return seed + SEED_OFFSET + WORLD_NAMES.index(world)


@dataclasses.dataclass(frozen=True)
class PredictabilityArgs:
    worlds: tuple[str, ...] = ("plane", "2d", "2d3d", "3d")
    envs: int = 64
    starts_s: tuple[float, ...] = FloorConfig.starts_s
    """Window starts, s into each world's rollout (multiples of 0.5 s)."""
    push_mps: float = FloorConfig.push_mps
    """The perturbation: m/s added to one twin's base velocity along its heading."""
    seed: int = 0
    platform: str = "quadruped_scripted"
    run: str | None = None
    """A trained run: its final error on the same (unperturbed) windows is reported beside the floor."""
    json: str | None = None


def floor_report(args: PredictabilityArgs) -> dict:
    config = FloorConfig(starts_s=args.starts_s, push_mps=args.push_mps, envs=args.envs, platform=args.platform)
    seeds = {world: world_seed(args.seed, world) for world in args.worlds}  # refuses an unknown name up front
    models = {"const_vel": ConstantVelocityModel()}
    if args.run:
        from fdm_jax.models.runs import load_model
        models["model"] = load_model(args.run, platform=args.platform)
    worlds = {world: floor_metrics(twin_windows(config, world, seed), models) for world, seed in seeds.items()}
    return {"config": dataclasses.asdict(config), "seed": args.seed, "run": args.run, "worlds": worlds}


def main(args: PredictabilityArgs) -> dict:
    report = floor_report(args)
    emit_json(report, args.json)
    return report


if __name__ == "__main__":
    configure_runtime()
    main(tyro.cli(PredictabilityArgs))
