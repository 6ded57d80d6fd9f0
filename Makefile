# Needs only python3 (3.10+) and make: `make test` builds .venv from the project's files.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
LAB_STAMP := $(VENV)/.installed-lab
PYTEST_ARGS ?=
# Extra arguments of `vslib notebooks` for `make figures`, e.g. NOTEBOOKS_ARGS="01 -p mode=sampled".
NOTEBOOKS_ARGS ?=
# Extra arguments of `jupyter lab` for `make lab`, e.g. LAB_ARGS="--no-browser --port 8890".
LAB_ARGS ?=
EXTRAS := test,pybullet,notebooks,book,sweeps,fast

# The venv has the pybullet extra: its tests must run, not skip (tests/conftest.py).
export VSLIB_REQUIRE_EXTRAS := 1
# No MPLBACKEND is exported: tests/conftest.py picks Agg for the tests, and the notebook
# kernels get the inline backend from the runner (vslib/runner.py), so that the executed
# notebooks and JupyterLab show every figure.

.PHONY: readme-images venv test test-fast figures book lab bench lint clean

venv: $(STAMP)

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)

# Reinstall only when the dependency declarations change. The pins in constraints.txt
# (and constraints-lab.txt for the lab, book and browser-test packages) were made on
# Python 3.11 and several need it (numpy, scipy, matplotlib, ipython), so on Python 3.10
# pip resolves the unpinned ranges of pyproject.toml instead.
$(STAMP): pyproject.toml constraints.txt constraints-lab.txt | $(BIN)/python
	$(BIN)/python -m pip install --upgrade pip
	@if $(BIN)/python -c 'import sys; sys.exit(sys.version_info < (3, 11))'; then \
		pins='-c constraints.txt -c constraints-lab.txt'; \
	else \
		pins=''; echo "warning: $$($(BIN)/python -V) is older than the 3.11 of constraints.txt; installing unpinned"; \
	fi; \
	echo "$(BIN)/python -m pip install $$pins -e '.[$(EXTRAS)]'"; \
	$(BIN)/python -m pip install $$pins -e '.[$(EXTRAS)]'
	touch $@

# The browser test of the book runs where /usr/bin/chromium exists (CI installs it in
# .ci/run; elsewhere: apt-get install chromium) and is skipped, with the reason, elsewhere.
test: venv
	$(BIN)/python -m pytest -n 2 --dist loadgroup $(PYTEST_ARGS)

test-fast: venv
	$(BIN)/python -m pytest -n 2 -m "not notebook and not browser" $(PYTEST_ARGS)

# Every notebook at full size: figures into figures/, summaries into figures/summaries/,
# executed copies into build/notebooks/. With -p (or --ci) in NOTEBOOKS_ARGS the run goes
# to build/runs/<notebook>-<parameters>/ instead and the default figures stay.
# Two notebooks at a time (-j 2: the notebooks wait on their kernels, and on two cores
# that halves the time); each is named as it starts and as it ends. The worker pools
# of notebooks 05-07 then get half the cores each, one on two cores (VSLIB_PROCESSES).
# The longest ones start first so that the two slots finish together; NOTEBOOKS_ARGS
# replaces the list.
FIGURES_ORDER := 06_baselines 07_robustness 05_pybullet 08_identifiability 01_one_point 04_six_dof 03_line 02_three_points
# After the default run, every number the README quotes is checked against the new
# summaries (docs/numbers.yaml, docs/numbers.py): a run that changes one fails here.
figures: venv
	$(BIN)/vslib notebooks -j 2 $(if $(strip $(NOTEBOOKS_ARGS)),$(NOTEBOOKS_ARGS),$(FIGURES_ORDER))
	$(if $(strip $(NOTEBOOKS_ARGS)),,$(BIN)/python docs/numbers.py figures/summaries)

# The README shows a few of the figures from docs/img/ (committed, about 1 MB); after
# `make figures`, this refreshes them from figures/.
README_IMAGES := one_point_image_plane.gif pybullet_camera_view.gif fig06a_image_error.png \
	fig01_setup.png fig12_normal_error.png
readme-images:
	cp $(addprefix figures/,$(README_IMAGES)) docs/img/

# Static HTML site of the executed notebooks in build/site/ (index.html); runs the
# notebooks first when build/notebooks/ lacks some of them. Then, where Chromium is
# installed, opens every page headless and saves screenshots to build/site/screenshots/.
book: venv
	$(BIN)/python book/build.py --run-missing
	$(BIN)/python book/check.py build/site --if-available

$(LAB_STAMP): $(STAMP) constraints-lab.txt
	$(BIN)/python -m pip install -c constraints.txt -c constraints-lab.txt -e '.[$(EXTRAS),lab]'
	touch $@

# Inline figures (no MPLBACKEND reaches the kernels), CurveZMQ between server and kernels,
# --allow-root only when run as root (the usual case in a container).
lab: $(LAB_STAMP)
	env -u MPLBACKEND $(BIN)/jupyter lab notebooks/ \
		--KernelManager.transport_encryption=auto \
		$$(if [ "$$(id -u)" = 0 ]; then echo --allow-root; fi) $(LAB_ARGS)

bench: venv
	$(BIN)/python benchmarks/bench_control_step.py
	$(BIN)/python benchmarks/bench_batched.py
	$(BIN)/python benchmarks/bench_sweeps.py
	$(BIN)/python benchmarks/bench_baselines.py
	$(BIN)/python benchmarks/bench_outputs.py
	$(BIN)/python benchmarks/bench_ode.py

lint: venv
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

clean:
	rm -rf build/ .pytest_cache/ .ruff_cache/ *.egg-info/
	find . -path ./$(VENV) -prune -o \
		\( -name __pycache__ -o -name .ipynb_checkpoints \) -type d -prune -exec rm -rf {} +
