# Needs only python3 (3.10+) and make: `make test` builds .venv from the project's files.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
LAB_STAMP := $(VENV)/.installed-lab
PYTEST_ARGS ?=

# No display on CI; also inherited by the papermill kernels.
export MPLBACKEND := Agg
# The venv has the pybullet extra: its tests must run, not skip (tests/conftest.py).
export VSLIB_REQUIRE_EXTRAS := 1

.PHONY: venv test test-fast figures lab bench lint clean

venv: $(STAMP)

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)

# Reinstall only when the dependency declarations change. The pins in constraints.txt
# were made on Python 3.11 and several need it (numpy, scipy, matplotlib, ipython), so
# on Python 3.10 pip resolves the unpinned ranges of pyproject.toml instead.
$(STAMP): pyproject.toml constraints.txt | $(BIN)/python
	$(BIN)/python -m pip install --upgrade pip
	@if $(BIN)/python -c 'import sys; sys.exit(sys.version_info < (3, 11))'; then \
		pins='-c constraints.txt'; \
	else \
		pins=''; echo "warning: $$($(BIN)/python -V) is older than the 3.11 of constraints.txt; installing unpinned"; \
	fi; \
	echo "$(BIN)/python -m pip install $$pins -e '.[test,pybullet]'"; \
	$(BIN)/python -m pip install $$pins -e '.[test,pybullet]'
	touch $@

test: venv
	$(BIN)/python -m pytest $(PYTEST_ARGS)

test-fast: venv
	$(BIN)/python -m pytest -m "not notebook" $(PYTEST_ARGS)

figures: venv
	$(BIN)/python -m vslib.run_notebooks --all

$(LAB_STAMP): $(STAMP) constraints-lab.txt
	$(BIN)/python -m pip install -c constraints.txt -c constraints-lab.txt -e '.[notebooks]'
	touch $@

lab: $(LAB_STAMP)
	$(BIN)/jupyter lab notebooks/

bench: venv
	$(BIN)/python benchmarks/bench_control_step.py

lint: venv
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

clean:
	rm -rf build/ .pytest_cache/ .ruff_cache/ *.egg-info/
	find . -path ./$(VENV) -prune -o \
		\( -name __pycache__ -o -name .ipynb_checkpoints \) -type d -prune -exec rm -rf {} +
