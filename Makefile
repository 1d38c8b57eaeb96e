# demokit: `make demo` runs the main job, `make test` runs every check.
# Both set themselves up on a fresh machine with nothing but Python 3.11.

PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin
TASK   ?= mountaincar-rr
DEMO_OUT ?= demo-out
export SDL_VIDEODRIVER ?= dummy
export SDL_AUDIODRIVER ?= dummy
export MUJOCO_GL ?= egl

.PHONY: setup test lint lowest demo bench clean

# torch 2.13.0 goes first: a CPU build of it is on this machine's disk, and the
# project's range then installs nothing more.
$(BIN)/.installed: pyproject.toml
	@echo "setup 1/4: the virtual environment $(VENV)"
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	@echo "setup 2/4: upgrading pip"
	$(BIN)/python -m pip install --quiet --upgrade pip
	@echo "setup 3/4: installing torch 2.13.0 (the largest package)"
	$(BIN)/python -m pip install --quiet torch==2.13.0
	@echo "setup 4/4: installing demokit and its extras (.[all,dev])"
	$(BIN)/python -m pip install --quiet -e ".[all,dev]"
	@echo "setup done: $(VENV) is ready"
	touch $@

setup: $(BIN)/.installed

lint: setup
	$(BIN)/ruff check demokit tests benchmarks
	$(BIN)/ruff format --check demokit tests benchmarks
	$(BIN)/mypy demokit
	$(BIN)/lint-imports --no-cache

# The command line on the lowest versions pyproject.toml allows of typer, click and rich.
lowest: setup
	$(BIN)/python .ci/lowest_versions.py

# Two test workers share two cores: one BLAS thread each avoids oversubscription.
test: export OPENBLAS_NUM_THREADS = 1
test: lint lowest
	$(BIN)/pytest -n 2 -q

demo: setup
	$(BIN)/demokit demo --task $(TASK) --out $(DEMO_OUT)

bench: setup
	@for b in benchmarks/bench_*.py; do echo "== $$b"; $(BIN)/python $$b; done

clean:
	rm -rf $(VENV) $(DEMO_OUT) .pytest_cache .mypy_cache .ruff_cache
