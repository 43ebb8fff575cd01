# The whole set-up: `make demo` and `make test`. Both create .venv when it is missing.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
# torch is installed first, pinned, so that installing torchrl does not pull a CUDA build.
# Elsewhere: TORCH_SPEC="torch" (or your own wheel) picks your build.
TORCH_SPEC ?= torch==2.13.0
STAMP := $(VENV)/.installed

.PHONY: demo test test-fast lint install clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)

$(STAMP): $(BIN)/python pyproject.toml
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet "$(TORCH_SPEC)"
	$(BIN)/python -m pip install --quiet -e ".[dev,distributed]"
	touch $(STAMP)

install: $(STAMP)

demo: $(STAMP)
	MUJOCO_GL=egl WANDB_MODE=offline $(BIN)/goalmap run recipes/fetch_reach.yaml --out runs/demo

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

# everything: lint, then every test (training, worker processes, the CLI in subprocesses), a
# pytest-xdist worker per core, each test file on one worker (module fixtures are shared)
test: lint
	MUJOCO_GL=egl WANDB_MODE=offline $(BIN)/python -m pytest -q -n auto --dist loadfile --durations=15

# the edit loop: no training, no worker processes
test-fast: $(STAMP)
	MUJOCO_GL=egl WANDB_MODE=offline $(BIN)/python -m pytest -q -m "not slow" -n auto --dist loadfile

clean:
	rm -rf runs
