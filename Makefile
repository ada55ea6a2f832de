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

.PHONY: setup demo test lint unit suite suite-full clean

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

clean:
	rm -rf $(VENV) runs .pytest_cache .ruff_cache
