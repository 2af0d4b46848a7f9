#!/usr/bin/env bash
# A learned quadruped's PPO (PLATFORM: quadruped, the default, or quadruped_quiet) on one GPU (MJX physics), stopped before 9 minutes: every finished 10M-step
# chunk's checkpoint is kept, and rerunning the script resumes from the last one (it is `train-policy`, resumable).
# Needs fdm_jax with a CUDA jax (`pip install -e '.[gpu]'`). PLATFORM, OUT and STEPS override the defaults.
# brax's Go1 joystick layout: 8192 envs, 32 minibatches of 1024, each iteration 8192 x 20 x 4 env steps.
# The MJX path is domain-randomised as MuJoCo C's (LocomotionConfig.randomisation).
set -euo pipefail
cd "$(dirname "$0")/.."
exec timeout 530 "${PYTHON:-python3}" -m fdm_jax train-policy --platform "${PLATFORM:-quadruped}" --backend mjx \
    --out "${OUT:-runs/policy_gpu_${PLATFORM:-quadruped}}" --steps "${STEPS:-200000000}" \
    --ppo-set num_envs=8192 batch_size=1024 num_minibatches=32 chunk_steps=10000000 num_eval_envs=256
