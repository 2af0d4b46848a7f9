#!/usr/bin/env bash
# Every stage's throughput on one GPU in under 8 minutes, printed as one JSON (experiments/device_check.py).
# Needs fdm_jax with a CUDA jax: `pip install -e '.[gpu]'` (or PYTHON=path/to/venv/bin/python).
set -euo pipefail
cd "$(dirname "$0")/.."
exec timeout 480 "${PYTHON:-python3}" experiments/device_check.py "$@"
