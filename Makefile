# Every target sets itself up: on a fresh machine `make run` and `make test` are all a user types.
PYTHON ?= python3.11
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
OUT ?= out
# Two CPU devices let the sharding code run on this machine's cores.
export XLA_FLAGS ?= --xla_force_host_platform_device_count=2

.PHONY: setup test run collect bench clean

setup: $(STAMP)

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[test]'
	touch $(STAMP)

test: setup
	$(PY) -m pytest -q tests

collect: setup
	$(PY) -m fdm_jax collect --preset demo --platform quadruped --world train --out $(OUT)/data/train --overwrite

run: setup
	$(PY) -m fdm_jax collect --preset demo --platform quadruped --world train --out $(OUT)/data/train --overwrite

bench: setup
	$(PY) -m fdm_jax bench collect --json $(OUT)/bench_collect.json

clean:
	rm -rf $(OUT)
