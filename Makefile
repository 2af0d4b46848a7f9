# Every target sets itself up: on a fresh machine `make run` and `make test` are all a user types.
PYTHON ?= python3.11
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
OUT ?= out
FDM := $(PY) -m fdm_jax

.PHONY: setup test run medium collect train eval navigate bench clean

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

# The main job at demo scale: collect, train, evaluate against the baselines, plan; prints the tables.
run: setup
	$(PY) experiments/comparison.py --scale demo --out $(OUT)
	$(MAKE) --no-print-directory navigate

# About 100k training windows in collect-then-train rounds, the ablations, 32-episode navigation rows and
# the fine-tune on the planner's own candidates: about 9 hours on 2 CPU cores; every stage resumable,
# rerun to continue.
MEDIUM_OUT ?= $(OUT)/medium
medium: setup
	$(PY) experiments/comparison.py --scale medium --out $(MEDIUM_OUT)
	$(PY) experiments/navigation.py --scale medium --out $(MEDIUM_OUT)
	$(PY) experiments/candidate_training.py --scale medium --out $(MEDIUM_OUT)

collect: setup
	$(FDM) collect --preset demo --platform quadruped --world train --out $(OUT)/data/train --resume

train: collect
	$(FDM) train --preset demo --data $(OUT)/data/train --model fdm --out $(OUT)/runs/fdm --resume

eval: setup
	$(PY) experiments/comparison.py --scale demo --out $(OUT)

navigate: setup
	$(PY) experiments/navigation.py --scale demo --out $(OUT)

bench: setup
	$(FDM) bench collect --json $(OUT)/bench_collect.json
	$(FDM) bench train --json $(OUT)/bench_train.json
	$(FDM) bench plan --json $(OUT)/bench_plan.json

clean:
	rm -rf $(OUT)
