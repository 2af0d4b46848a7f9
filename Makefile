# Every target sets itself up: on a fresh machine `make run` and `make test` are all a user types.
PYTHON ?= python3.11
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
OUT ?= out
FDM := $(PY) -m fdm_jax

.PHONY: setup test run medium collect train bench clean

setup: $(STAMP)

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[test,view]'
	touch $(STAMP)

# One worker per core (TEST_WORKERS=0: in-process); a test file runs on one worker, so the module-scoped
# fixtures (compiled functions, small datasets) are built once.
TEST_WORKERS ?= auto
test: setup
	$(PY) -m pytest -q -n $(TEST_WORKERS) --dist loadfile tests

# Every result at demo scale: collect, train, tune on validation data and tuning tiles, score the reporting
# sets once, write out/README.md (python -m fdm_jax reproduce). Rerun to continue where it stopped.
# REPRODUCE_FLAGS=--allow-dirty runs from a checkout with uncommitted changes (the page says so).
REPRODUCE_FLAGS ?=
run: setup
	$(FDM) reproduce --scale demo --out $(OUT) $(REPRODUCE_FLAGS)

# The same at about 100k training windows in collect-then-train rounds: hours on 2 CPU cores.
MEDIUM_OUT ?= $(OUT)/medium
medium: setup
	$(FDM) reproduce --scale medium --out $(MEDIUM_OUT) $(REPRODUCE_FLAGS)

# --resume continues what an earlier call left, and is refused where there is nothing yet.
collect: setup
	$(FDM) collect --preset demo --platform quadruped --world train --out $(OUT)/data/train \
		$(if $(wildcard $(OUT)/data/train),--resume)

train: collect
	$(FDM) train --preset demo --data $(OUT)/data/train --model fdm --out $(OUT)/runs/fdm \
		$(if $(wildcard $(OUT)/runs/fdm),--resume)

bench: setup
	$(FDM) bench collect --json $(OUT)/bench_collect.json
	$(FDM) bench train --json $(OUT)/bench_train.json
	$(FDM) bench plan --json $(OUT)/bench_plan.json

clean:
	rm -rf $(OUT)
