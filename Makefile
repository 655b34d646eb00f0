# ahmpc: every entry point of the study. See README.md.
PY ?= .venv/bin/python
export OMP_NUM_THREADS := 1
export MKL_NUM_THREADS := 1
export MPLBACKEND := Agg
export OPENBLAS_NUM_THREADS := 1
# dvc stage commands call `python`: the project's venv
export PATH := $(CURDIR)/.venv/bin:$(PATH)

.PHONY: install study test bench bench-jit quick clean-quick

.venv/bin/python:
	python3.11 -m venv .venv || python3 -m venv .venv

install: .venv/bin/python
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q "torch==2.13.0"
	$(PY) -m pip install -q -e ".[dev]"
	$(PY) -m dvc config core.analytics false

# Install and reproduce every result of the study (paper scale).
study: install
	.venv/bin/dvc repro

# Install and run the tests (the command CI runs).
test: install
	$(PY) -m pytest -q

bench: install
	$(PY) -m ahmpc.bench

# The same with compiled NLP functions (gcc; the first run compiles and caches 2 x 50 NLPs).
bench-jit: install
	$(PY) -m ahmpc.bench --jit

# Every stage with tiny budgets, in a scratch copy; committed results are untouched.
quick: install
	$(PY) -m ahmpc.quick
