"""Locomotion policies trained with brax's PPO (`brax.training.agents.ppo.train`) on `LocomotionEnv`.

`train_policy(cfg, out)` runs one `ppo.train` call for the whole run, checkpointing every `chunk_steps` env
steps: a chunk's checkpoint is `out/chunks/NNN/policy.{msgpack,json}` (the published policy's files with the
value network's parameters too) beside `done.json`, so each one is a loadable policy (a checkpoint to choose
among) and the state training goes on from: data only, about 0.8 MB, and a run directory moves to another
machine and resumes there. A killed run resumes at its last checkpoint with a new call that restores the
parameters and observation statistics (`restore_params`); its envs start new episodes at the curriculum's
initial levels and Adam's moments and the adapted learning rate start afresh, as brax restores parameters
only. Within a call nothing restarts: envs keep their curriculum levels from chunk to chunk (restarting them
at every chunk spent about half of each 5M-step chunk climbing back to the level the last one had reached).
Progress goes to `out/progress.jsonl` (one line per eval: total steps, eval reward, episode length, the
reward terms; and one per tenth of a chunk with the means over the training episodes that ended in it,
`episode/`: their length, reward terms, curriculum level and metres walked) and to TensorBoard under
`out/tb`. The policy so far is `out/policy.msgpack` (flax's msgpack of the normaliser and policy
parameters: data only, never a pickle) beside `out/policy.json` (its configs, steps trained and commit);
`fdm_jax.robots.policy.load_policy` loads it.
"""

from __future__ import annotations

import dataclasses
import json
import pathlib
import time
from typing import Literal

import jax

from fdm_jax.configs import with_assignments
from fdm_jax.io import OutDir, write_bytes_atomic, write_json_atomic
from fdm_jax.locomotion import brax_compat
from fdm_jax.locomotion.env import ENV_REVISION, LocomotionConfig, LocomotionEnv, RewardScales, wrap_for_training
from fdm_jax.provenance import checkout_commit
from fdm_jax.robots.learned import ResidualConfig
from fdm_jax.robots.policy import META_FILE, POLICY_FILE, PolicyNetwork, load_training_params, save_policy


@dataclasses.dataclass(frozen=True)
class PPOConfig:
    """brax PPO's settings (names as `ppo.train`'s), legged_gym's (rsl_rl) where they differ from brax's
    defaults: the learning rate adapted to keep the policy's KL step near desired_kl. The entropy bonus is a
    tenth of legged_gym's: a residual over a gait that already walks needs little exploration. One iteration
    collects num_envs x unroll_length x (batch_size * num_minibatches / num_envs) env steps. A checkpoint
    is written every chunk_steps (`train_policy`), with evals_per_chunk evals in between, deterministic (the
    policy's mean, which the learned platform runs), from num_eval_envs fresh episodes."""

    num_timesteps: int = 50_000_000
    chunk_steps: int = 5_000_000
    num_envs: int = 512
    unroll_length: int = 20
    batch_size: int = 256
    num_minibatches: int = 8
    num_updates_per_batch: int = 4
    learning_rate: float = 1e-3
    learning_rate_schedule: str = "ADAPTIVE_KL"
    desired_kl: float = 0.01
    clipping_epsilon: float = 0.2
    entropy_cost: float = 1e-3
    discounting: float = 0.99
    gae_lambda: float = 0.95
    max_grad_norm: float = 1.0
    evals_per_chunk: int = 2
    num_eval_envs: int = 32
    seed: int = 0

    def __post_init__(self):
        if (self.batch_size * self.num_minibatches) % self.num_envs:
            raise ValueError(f"PPOConfig: batch_size * num_minibatches = {self.batch_size * self.num_minibatches} "
                             f"must be a multiple of num_envs = {self.num_envs} (brax's PPO splits the "
                             "envs' unrolls into minibatches)")
        if self.chunk_steps <= 0 or self.num_timesteps <= 0:
            raise ValueError("PPOConfig: num_timesteps and chunk_steps must be positive")


@dataclasses.dataclass(frozen=True)
class PolicyTrainConfig:
    env: LocomotionConfig = LocomotionConfig()
    ppo: PPOConfig = PPOConfig()
    network: PolicyNetwork = PolicyNetwork()


def _progress(out: pathlib.Path) -> list[dict]:
    path = out / "progress.jsonl"
    if not path.exists():
        return []
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def _check_resumable(out: pathlib.Path, cfg: PolicyTrainConfig) -> None:
    saved = out / "train_config.json"
    wanted = _config_json(cfg)
    if saved.exists() and json.loads(saved.read_text()) != wanted:
        raise ValueError(f"{saved} holds another training config than the one asked for: resume with the same "
                         "settings, or train into a new --out directory")
    write_json_atomic(saved, wanted)


def _config_json(cfg: PolicyTrainConfig) -> dict:
    """The config as train_config.json holds it, with the env's revision: a run trained under other env
    semantics than the code's is refused on resume, though its config fields are the same."""
    return {**json.loads(json.dumps(dataclasses.asdict(cfg))), "env_revision": ENV_REVISION}


def train_policy(cfg: PolicyTrainConfig, out: pathlib.Path, backend: str = "auto", commit: str | None = None,
                 progress: bool = True, devices: int = 1) -> dict:
    """Train (or resume) into `out`; returns policy.json's content. A chunk is done when
    `out/chunks/NNN/done.json` exists, beside its checkpoint; the policy so far is published as
    `out/policy.{msgpack,json}` at each (policy.json's "complete" says whether the run is).

    devices: this process's devices brax's PPO runs on, data-parallel as brax does it (`pmap`: the envs
    split, gradients averaged); num_envs, num_eval_envs and batch_size must be multiples of it. Not part of
    the run: a run resumes on any count."""
    if not 1 <= devices <= jax.local_device_count():
        raise ValueError(f"--devices {devices}: this process has {jax.local_device_count()} device(s) (on a CPU, "
                         f"XLA_FLAGS=--xla_force_host_platform_device_count={max(devices, 1)} makes more)")
    for name in ("num_envs", "num_eval_envs", "batch_size"):
        if getattr(cfg.ppo, name) % devices:
            raise ValueError(f"PPOConfig.{name} = {getattr(cfg.ppo, name)} does not split over {devices} devices: "
                             f"make it a multiple of {devices}")
    brax_compat.install()
    out.mkdir(parents=True, exist_ok=True)
    _check_resumable(out, cfg)
    p = cfg.ppo
    eval_every, n_evals = _eval_grid(p)
    finished = finished_chunks(out)
    done_steps = json.loads((finished[-1] / "done.json").read_text())["total_steps"] if finished else 0
    evals_left = n_evals - len(finished) * p.evals_per_chunk
    if evals_left > 0:
        _train_call(cfg, LocomotionEnv(cfg.env, backend=backend), out, finished, done_steps, evals_left,
                    eval_every, commit, progress, devices)
    if not (out / META_FILE).exists():  # a run directory copied without its published policy
        last = finished_chunks(out)[-1]
        normalizer, policy, _ = _checkpoint(last)
        save_policy(out, normalizer, policy, json.loads((last / META_FILE).read_text()))
    return json.loads((out / META_FILE).read_text())


def _eval_grid(p: PPOConfig) -> tuple[int, int]:
    """(env steps between evals, evals in the run): brax trains whole iterations of batch_size x
    num_minibatches x unroll_length env steps, so an eval comes every chunk_steps / evals_per_chunk rounded
    up to whole iterations, and the run ends at the first chunk boundary at or past num_timesteps."""
    iteration = p.batch_size * p.num_minibatches * p.unroll_length
    eval_every = -(-p.chunk_steps // (p.evals_per_chunk * iteration)) * iteration
    chunks = -(-p.num_timesteps // (eval_every * p.evals_per_chunk))
    return eval_every, chunks * p.evals_per_chunk


def finished_chunks(out: pathlib.Path) -> list[pathlib.Path]:
    """The run's chunk directories that hold a finished checkpoint (`done.json`), in chunk order."""
    chunks = sorted((d for d in (out / "chunks").glob("*") if d.name.isdigit()), key=lambda d: int(d.name)) \
        if (out / "chunks").exists() else []
    return [d for d in chunks if (d / "done.json").exists()]


def _train_call(cfg: PolicyTrainConfig, env: LocomotionEnv, out: pathlib.Path, finished: list[pathlib.Path],
                offset: int, n_evals: int, eval_every: int, commit: str | None, progress: bool, devices: int) -> None:
    """One `ppo.train` call of n_evals x eval_every env steps from the last finished chunk (none: from
    scratch), checkpointing a chunk every evals_per_chunk evals."""
    from brax.training.agents.ppo import train as ppo

    p = cfg.ppo
    restore = _checkpoint(finished[-1]) if finished else None
    # What an interrupted call logged after its last checkpoint is trained again.
    _drop_progress_after(out, offset)
    writer, started, latest, evals = _tensorboard(out / "tb"), time.time(), {}, [0]

    def keep_params(step, make_policy, params):
        latest["params"] = params  # brax calls this just before the eval's progress_fn

    def log(step, metrics):
        if offset and step == 0:
            return  # the last checkpoint's eval, logged by the call that wrote it
        line = {"total_steps": offset + int(step), "seconds": time.time() - started,
                **{k: float(v) for k, v in metrics.items() if jax.numpy.ndim(v) == 0}}
        with open(out / "progress.jsonl", "a") as f:
            f.write(json.dumps(line) + "\n")
        for key, value in line.items():
            if key.startswith(("eval/", "episode/")):
                writer.add_scalar(key, value, line["total_steps"])
        if progress and "episode/curriculum_level" in line:
            print(f"steps {line['total_steps']:>11,}  training episodes: level "
                  f"{line['episode/curriculum_level']:.2f}, walked {line['episode/walked_m']:.1f} m, "
                  f"length {line['episode/length']:.0f}", flush=True)
        if "eval/episode_reward" not in line:
            return
        if progress:
            print(f"steps {line['total_steps']:>11,}  eval reward {line['eval/episode_reward']:8.2f}  "
                  f"length {line.get('eval/avg_episode_length', float('nan')):6.0f}  "
                  f"({line['seconds']:.0f} s into this call)", flush=True)
        if step > 0:
            evals[0] += 1
            if evals[0] % p.evals_per_chunk == 0:
                _save_chunk(out, cfg, env, out / "chunks" / f"{len(finished) + evals[0] // p.evals_per_chunk - 1:03d}",
                            latest["params"], line["total_steps"], commit)

    try:
        ppo.train(
            environment=env, num_timesteps=n_evals * eval_every, episode_length=cfg.env.episode_ticks,
            num_envs=p.num_envs, unroll_length=p.unroll_length, batch_size=p.batch_size,
            num_minibatches=p.num_minibatches, num_updates_per_batch=p.num_updates_per_batch,
            learning_rate=p.learning_rate, learning_rate_schedule=p.learning_rate_schedule,
            desired_kl=p.desired_kl, clipping_epsilon=p.clipping_epsilon,
            entropy_cost=p.entropy_cost, discounting=p.discounting,
            gae_lambda=p.gae_lambda, max_grad_norm=p.max_grad_norm, normalize_observations=True,
            num_evals=n_evals + 1, num_eval_envs=p.num_eval_envs, deterministic_eval=True,
            log_training_metrics=True, training_metrics_steps=max(p.chunk_steps // 10, 1),
            seed=p.seed + len(finished), network_factory=cfg.network.factory(), progress_fn=log,
            policy_params_fn=keep_params, wrap_env_fn=wrap_for_training, max_devices_per_host=devices,
            restore_params=restore)
    finally:
        writer.close()


def _save_chunk(out: pathlib.Path, cfg: PolicyTrainConfig, env: LocomotionEnv, chunk_dir: pathlib.Path, params,
                total_steps: int, commit: str | None) -> None:
    """The chunk's checkpoint, the published policy, then done.json (a chunk without it is trained again)."""
    meta = _meta(out, cfg, env, total_steps, commit, complete=total_steps >= cfg.ppo.num_timesteps)
    save_policy(chunk_dir, *params[:2], meta, value_params=params[2])
    # The policy so far, after every chunk: a long run can be evaluated while it trains.
    save_policy(out, *params[:2], meta)
    write_json_atomic(chunk_dir / "done.json", {"total_steps": total_steps})


def _checkpoint(chunk_dir: pathlib.Path) -> tuple:
    """(normaliser, policy, value) parameters a finished chunk left (`load_training_params`)."""
    if not (chunk_dir / POLICY_FILE).exists():
        raise FileNotFoundError(f"{chunk_dir} is a finished chunk without its checkpoint {POLICY_FILE}: a run "
                                "written before chunks kept their checkpoints as policy directories (brax's "
                                "orbax step directories there) cannot go on; train into a new --out directory")
    return load_training_params(chunk_dir)


def _meta(out: pathlib.Path, cfg: PolicyTrainConfig, env: LocomotionEnv, total_steps: int, commit: str | None,
          complete: bool) -> dict:
    """policy.json's content after `total_steps`: configs, sizes, the commit and the eval curve so far."""
    return {"train_config": _config_json(cfg), "total_steps": total_steps, "complete": complete, "commit": commit,
            "observation_size": env.observation_size, "action_size": env.action_size,
            "curve": [{k: v for k, v in line.items() if k in ("total_steps", "eval/episode_reward",
                                                             "eval/avg_episode_length")}
                      for line in _progress(out) if "eval/episode_reward" in line]}


def _drop_progress_after(out: pathlib.Path, total_steps: int) -> None:
    kept = [line for line in _progress(out) if line["total_steps"] <= total_steps]
    write_bytes_atomic(out / "progress.jsonl", "".join(json.dumps(line) + "\n" for line in kept).encode())


def _tensorboard(logdir: pathlib.Path):
    from tensorboardX import SummaryWriter

    return SummaryWriter(str(logdir), flush_secs=10)


POLICY_PLATFORMS = ("quadruped", "quadruped_quiet")


def platform_config(platform: str) -> PolicyTrainConfig:
    """The training config of a learned platform: `quadruped` perceptive (height scan observed) on the
    locomotion world; `quadruped_quiet` blind over the low-clearance trot, with ten times the torque penalty,
    as the paper's "quiet" Barry policy."""
    if platform == "quadruped":
        return PolicyTrainConfig()
    if platform == "quadruped_quiet":
        rewards = dataclasses.replace(RewardScales(), torques=10 * RewardScales().torques)
        return PolicyTrainConfig(env=LocomotionConfig(platform=platform, rewards=rewards,
                                                      residual=ResidualConfig(perceptive=False)))
    raise ValueError(f"unknown policy platform {platform!r}: choose one of {', '.join(POLICY_PLATFORMS)}")


@dataclasses.dataclass(frozen=True)
class TrainPolicyArgs:
    """Train a locomotion policy with brax's PPO on our terrain (resumable: rerun the same command)."""

    platform: Literal["quadruped", "quadruped_quiet"] = "quadruped"
    """Which learned platform (`platform_config`)."""
    out: OutDir = pathlib.Path("runs/policy")
    """Run directory: checkpoints, progress.jsonl, TensorBoard (tb/), and policy.msgpack + policy.json."""
    steps: int | None = None
    """Env steps in all (default: the platform config's)."""
    ppo_set: tuple[str, ...] = ()
    """PPOConfig changes, FIELD=VALUE each (e.g. num_envs=8192 batch_size=512 num_minibatches=16)."""
    seed: int = 0
    """PPO's seed (each chunk adds its index)."""
    backend: Literal["auto", "mjx", "mujoco"] = "auto"
    """Physics: auto is mujoco (MuJoCo C) on a CPU, mjx on an accelerator."""
    devices: int = 1
    """Devices of this process PPO runs on, data-parallel as brax does it (num_envs, num_eval_envs and
    batch_size multiples of it)."""
    progress: bool = True
    """Print a line per eval."""


def train_policy_main(args: TrainPolicyArgs) -> dict:
    cfg = platform_config(args.platform)
    ppo = with_assignments(dataclasses.replace(cfg.ppo, seed=args.seed), args.ppo_set, "ppo-set")
    if args.steps is not None:
        ppo = dataclasses.replace(ppo, num_timesteps=args.steps)
    cfg = dataclasses.replace(cfg, ppo=ppo)
    meta = train_policy(cfg, args.out, backend=args.backend, commit=checkout_commit(), progress=args.progress,
                        devices=args.devices)
    print(f"trained {args.platform} for {meta['total_steps']:,} env steps -> {args.out / 'policy.msgpack'}")
    return meta
