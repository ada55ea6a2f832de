# Two entry points for a fresh machine (see README):
#   make demo   set up, then run the main job: docking scenario end to end (multi-process, lockstep)
#   make test   set up, then lint, unit/integration tests and the CI robustness suite
PYTHON ?= python3
VENV ?= .venv
# The CPU build of torch (on the project's machines this version is served from a local file).
# Elsewhere: TORCH="torch" for the default build, or install a CUDA build first (README).
TORCH ?= torch==2.13.0
BIN := $(VENV)/bin
export MUJOCO_GL ?= egl

.PHONY: setup demo test lint unit suite suite-full dataset train clean

setup: $(VENV)/.installed

$(VENV)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/python -c "import torch" 2>/dev/null || $(BIN)/pip install --quiet "$(TORCH)"
	$(BIN)/pip install --quiet -e ".[test,onnx,live]"
	touch $@

demo: setup
	$(BIN)/cosim run scenarios/nominal.yaml --out runs/nominal

lint: setup
	$(BIN)/ruff check .

# The tests also cover the Ray path of dataset generation (a local Ray instance), so they install
# the optional extra; `make demo` does not need it.
$(VENV)/.installed-ray: $(VENV)/.installed
	$(BIN)/pip install --quiet -e ".[ray]"
	touch $@

unit: setup $(VENV)/.installed-ray
	$(BIN)/pytest -q

suite: setup
	$(BIN)/cosim suite scenarios/ci --junit runs/ci/junit.xml --out runs/ci

# The full-size robustness suite: every CI scenario with 20 episodes (about an hour on 2 cores).
suite-full: setup
	$(BIN)/cosim suite scenarios/ci --episodes 20 --junit runs/ci-full/junit.xml --out runs/ci-full

test: lint unit suite

# The learned policy's long jobs (docs/learning.md): each resumes where it stopped when rerun.
DATA ?= $(HOME)/.cache/scout-dock-cosim/datasets/dvdp-v1
TRAIN_OUT ?= $(HOME)/.cache/scout-dock-cosim/train/dvdp_compact-v1

dataset: setup
	$(BIN)/cosim dataset generate --out $(DATA) --samples 10000 --workers 2 --seed 0 --no-progress
	$(BIN)/cosim dataset manifest $(DATA) --out datasets/dvdp-v1.json --no-progress

train: setup
	$(BIN)/cosim train --data $(DATA) --policy dvdp_compact --out $(TRAIN_OUT) --epochs 20 --lr 3e-4 \
		--batch-size 16 --seed 0 --no-progress

clean:
	rm -rf $(VENV) runs .pytest_cache .ruff_cache
