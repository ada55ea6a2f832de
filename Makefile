# Two entry points for a fresh machine (see README):
#   make demo   set up, then run the main job: docking scenario end to end (multi-process, lockstep)
#   make test   set up, then lint, every test but the slow ones, and the CI robustness suite
# Test tiers (README, "Tests"): make unit (fast, in-process), make test-integration (in-process,
# seconds each), make test-process (processes, Zenoh, Ray), make pytest (all three),
# make test-slow (long closed-loop runs, on demand).
PYTHON ?= python3
VENV ?= .venv
# The CPU build of torch (on the project's machines this version is served from a local file).
# Elsewhere: TORCH="torch" for the default build, or install a CUDA build first (README).
TORCH ?= torch==2.13.0
BIN := $(VENV)/bin
export MUJOCO_GL ?= egl

.PHONY: setup demo test lint unit test-integration test-process pytest test-slow suite suite-full dataset render train variants clean

setup: $(VENV)/.installed

$(VENV)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/python -c "import torch" 2>/dev/null || $(BIN)/pip install --quiet "$(TORCH)"
	$(BIN)/pip install --quiet -e ".[sim,test,onnx,live]"
	touch $@

demo: setup
	$(BIN)/cosim run scenarios/nominal.yaml

lint: setup
	$(BIN)/ruff check .

# The process tier also covers the Ray path of dataset generation and sweeps (a local Ray
# instance), so it installs the optional extra; `make demo` and `make unit` do not need it.
$(VENV)/.installed-ray: $(VENV)/.installed
	$(BIN)/pip install --quiet -e ".[ray]"
	touch $@

# Extra pytest arguments for the test targets, e.g. PYTEST_ARGS="-x" or PYTEST_ARGS="-k dwa".
PYTEST_ARGS ?=
# Every pytest target runs on PYTEST_JOBS pytest-xdist workers, one test file per worker at a time
# (module fixtures are built once per file). Most process-tier tests wait on the processes they
# start, so two workers on two cores take about 0.7x the time of one. PYTEST_JOBS=1 runs the
# tests in this process, in file order (a debugger, `-x` on the first failure in order).
PYTEST_JOBS ?= 2
# $(call xdist,N): pytest-xdist options for N workers, nothing for 1.
xdist = $(if $(filter-out 1,$(1)),-n $(1) --dist loadfile)
PYTEST := $(BIN)/pytest -q $(call xdist,$(PYTEST_JOBS))

# The fast tier: in-process tests of a second or less (no OS processes, Zenoh sessions or Ray).
unit: setup
	$(PYTEST) -m "not process and not integration and not slow" $(PYTEST_ARGS)

# In-process but seconds each: model fits and exports, closed-loop episodes, property sweeps.
test-integration: setup
	$(PYTEST) -m "integration and not process and not slow" $(PYTEST_ARGS)

# Node graphs over Zenoh, cosim subprocesses, fresh interpreters, Ray.
test-process: setup $(VENV)/.installed-ray
	$(PYTEST) -m "process and not slow" $(PYTEST_ARGS)

# Every test but the slow ones (the three tiers above): what `make test` runs.
pytest: setup $(VENV)/.installed-ray
	$(PYTEST) $(PYTEST_ARGS)

# The long closed-loop runs (harsher CI variants among them); not part of `make test`. In this
# process: some of them run on the wall clock and must not share the cores with each other.
test-slow: setup $(VENV)/.installed-ray
	$(BIN)/pytest -q -m slow $(PYTEST_ARGS)

# Scenarios side by side on SUITE_WORKERS processes, each its own run (a lockstep run is a
# function of scenario and seed, so the verdicts are those of one at a time). Each suite writes a
# new runs/suite-... folder (an earlier one is never overwritten); the JUnit file is the latest.
SUITE_WORKERS ?= 2
suite: setup
	$(BIN)/cosim suite scenarios/ci --workers $(SUITE_WORKERS) --junit runs/ci/junit.xml

# The full-size robustness suite: every CI scenario with 20 episodes (about an hour on 2 cores).
suite-full: setup
	$(BIN)/cosim suite scenarios/ci --episodes 20 --workers $(SUITE_WORKERS) --junit runs/ci-full/junit.xml

test: lint pytest suite

# The learned policy's long jobs (docs/learning.md): each resumes where it stopped when rerun.
DATA ?= $(HOME)/.cache/scout-dock-cosim/datasets/dvdp-v1
LABELS ?= datasets/dvdp-v1
CACHE ?= $(HOME)/.cache/scout-dock-cosim/render/dvdp-v1-128
TRAIN_OUT ?= $(HOME)/.cache/scout-dock-cosim/train/$(POLICY)-v2
INIT ?= models/dvdp_compact.safetensors
POLICY ?= dvdp_compact_kinematic
# the eval split first, then the train split; 500 ids a chunk
CHUNKS ?= $(shell seq 8000 500 9500) $(shell seq 0 500 7500)

# Expert rollouts chunk by chunk; each chunk's labels are exported into LABELS and committed
# there at once (a lost machine loses at most one chunk). A chunk already in LABELS is skipped.
dataset: setup
	@for start in $(CHUNKS); do \
	  stop=$$((start + 500)); name=$$(printf 'ids-%06d-%06d.npz.xz' $$start $$((stop - 1))); \
	  if [ -f $(LABELS)/labels/$$name ]; then echo "$$name: in $(LABELS)"; continue; fi; \
	  $(BIN)/cosim dataset generate --out $(DATA) --samples 10000 --workers 2 --seed 0 \
	    --ids $$start:$$stop --no-progress || exit 1; \
	  $(BIN)/cosim dataset labels $(DATA) --out $(LABELS) --ids $$start:$$stop --no-progress || exit 1; \
	  git -C $(LABELS) add . && git -C $(LABELS) commit -q \
	    -m "Dataset dvdp-v1: labels and render recipes of ids $$start-$$((stop - 1))" -- . || exit 1; \
	done

# The start frames rendered again from the recipes, at the compact model's 128 x 128 / stride 10.
render: setup
	$(BIN)/cosim dataset render $(LABELS) --out $(CACHE) --workers 2 --no-progress

# From the shipped weights (a lost machine never restarts from scratch), until validation stops
# improving; one torch thread (docs/learning.md, "Threads").
train: setup
	$(BIN)/cosim train --data $(CACHE) --policy $(POLICY) --init $(INIT) --out $(TRAIN_OUT) --epochs 30 \
		--patience 5 --lr 3e-4 --batch-size 16 --seed 0 --rollout-mix 1.0 --rollout-ramp-fraction 0.5 \
		--mirror-prob 0.5 --threads 1 --channels-last --no-progress

# Tables I/II: every comparison variant at the compact size, from scratch, the same epochs each,
# two runs side by side on one thread each; rerun to resume. Then cosim eval + cosim tables.
VARIANTS ?= dvdp_compact dvdp_no_crossatt_compact dvdp_no_ar_compact centerpose_compact \
	anygrasp_compact pvn3d_compact hoang_compact
VARIANT_EPOCHS ?= 10
VARIANT_OUT ?= $(HOME)/.cache/scout-dock-cosim/train/variants
variants: setup
	echo $(VARIANTS) | tr ' ' '\n' | xargs -P 2 -I{} $(BIN)/cosim train --data $(CACHE) --policy {} \
		--out $(VARIANT_OUT)/{} --epochs $(VARIANT_EPOCHS) --lr 3e-4 --batch-size 16 --seed 0 \
		--rollout-mix 1.0 --rollout-ramp-fraction 0.5 --mirror-prob 0.5 --threads 1 --channels-last --no-progress

clean:
	rm -rf $(VENV) runs .pytest_cache .ruff_cache
