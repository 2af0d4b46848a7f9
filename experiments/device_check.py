"""The throughput of every stage on one accelerator, printed as one JSON (`experiments/device_check.sh` runs
it in under 8 minutes on one GPU):

- MJX collection: the closed loop (controller, sensors, labels) on the training world at 1k, 4k and 16k envs,
  in physics steps/s and control ticks (env-steps) /s, with each size's compile time;
- FDM training: samples/s of the full train step at batch 2048 and 8192 (`bench train`);
- the planner: one MPPI call at 2048 candidates, 1 and 3 iterations (`bench plan`);
- PPO: env-steps (control ticks) /s of brax's PPO on the locomotion env (MJX), between its last two
  evaluations (so after compiling).

    python experiments/device_check.py [--quick]

--quick runs CPU-sized cases of the same code (the plane, tens of envs) to check the script itself.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import pathlib
import tempfile
import time

import fdm_jax

fdm_jax.configure_runtime()

import jax  # noqa: E402

from fdm_jax.data.bench import closed_loop  # noqa: E402
from fdm_jax.locomotion.env import LocomotionConfig  # noqa: E402
from fdm_jax.locomotion.train import PolicyTrainConfig, PPOConfig, train_policy  # noqa: E402
from fdm_jax.plan.bench import PlanBenchConfig, bench_plan  # noqa: E402
from fdm_jax.sim.env import PHYSICS_STEPS_PER_TICK  # noqa: E402
from fdm_jax.sim.rollout import Simulator  # noqa: E402
from fdm_jax.terrain import build_world  # noqa: E402
from fdm_jax.train.bench import bench_train  # noqa: E402


@dataclasses.dataclass(frozen=True)
class Sizes:
    world: str = "train"
    collect_envs: tuple[int, ...] = (1024, 4096, 16384)
    collect_seconds: float = 1.0
    train_batches: tuple[int, ...] = (2048, 8192)
    plan_population: int = 2048
    ppo_envs: int = 4096
    ppo_steps: int = 3 * 4096 * 20 * 2  # three segments of two PPO iterations each


QUICK = Sizes(world="plane", collect_envs=(16, 32), collect_seconds=0.1, train_batches=(64,), plan_population=64,
              ppo_envs=32, ppo_steps=3 * 32 * 20 * 2)


def collection(sizes: Sizes) -> list[dict]:
    world = build_world(sizes.world, 0)
    sim = Simulator("quadruped_scripted", world, "mjx")
    rows = []
    for envs in sizes.collect_envs:
        qpos, qvel = sim.spawn(0, envs)
        started = time.perf_counter()
        rate = closed_loop(sim, qpos, qvel, sizes.collect_seconds)  # compiles this size first
        compile_s = time.perf_counter() - started
        physics = rate().per_s
        rows.append({"envs": envs, "physics_steps_per_s": physics,
                     "control_ticks_per_s": physics / PHYSICS_STEPS_PER_TICK, "compile_s": compile_s,
                     "world": sizes.world})
    return rows


def ppo(sizes: Sizes) -> dict:
    envs = sizes.ppo_envs
    cfg = PolicyTrainConfig(
        env=LocomotionConfig(world=sizes.world),
        ppo=PPOConfig(num_timesteps=sizes.ppo_steps, chunk_steps=sizes.ppo_steps, num_envs=envs,
                      batch_size=envs // 4, num_minibatches=4, evals_per_chunk=3, num_eval_envs=min(envs, 128)))
    with tempfile.TemporaryDirectory() as out:
        started = time.perf_counter()
        train_policy(cfg, pathlib.Path(out), backend="mjx", progress=False)
        wall = time.perf_counter() - started
        lines = [json.loads(line) for line in open(f"{out}/progress.jsonl")]
    last, before = lines[-1], lines[-2]
    return {"num_envs": envs, "env_steps_per_s": (last["total_steps"] - before["total_steps"])
            / (last["seconds"] - before["seconds"]), "wall_s": wall, "steps": last["total_steps"]}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="CPU-sized cases, to check the script itself")
    sizes = QUICK if parser.parse_args().quick else Sizes()
    started = time.perf_counter()
    result = {"device": jax.devices()[0].device_kind, "platform": jax.default_backend(),
              "sizes": dataclasses.asdict(sizes)}
    result["collect_mjx"] = collection(sizes)
    result["train"] = [bench_train(batch=batch)["train"] for batch in sizes.train_batches]
    result["plan"] = bench_plan(cfg=PlanBenchConfig(populations=(sizes.plan_population,)))["plan"]
    result["ppo"] = ppo(sizes)
    result["wall_s"] = time.perf_counter() - started
    print(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
