# ahmpc: every entry point of the study. See README.md.
PY ?= .venv/bin/python
# threads: one per process, set by `import ahmpc` (ahmpc.pin_threads, the only place)
export MPLBACKEND := Agg
# scratch folder of `make quick`: one per project (override: make quick QUICK_DIR=...)
QUICK_DIR ?= $(or $(TMPDIR),/tmp)/ahmpc-quick-$(notdir $(CURDIR))-$(shell printf '%s' '$(CURDIR)' | sha256sum | cut -c1-8)
# dvc stage commands call `python`: the project's venv
export PATH := $(CURDIR)/.venv/bin:$(PATH)

.PHONY: install compile study test bench bench-vm quick clean-quick

.venv/bin/python:
	python3.11 -m venv .venv || python3 -m venv .venv

install: .venv/bin/python
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q "torch==2.13.0"
	$(PY) -m pip install -q -e ".[dev]"
	$(PY) -m dvc config core.analytics false

# Compile the NLP functions of every horizon into this machine's cache (once; later a check).
compile: install
	$(PY) -m ahmpc.tools.compile_mpc

# Install and reproduce every result of the study (paper scale). The params are checked
# first: dvc deletes a stage's outputs before its command could reject them.
study: compile
	$(PY) -m ahmpc.config --check --params params.yaml
	.venv/bin/dvc repro

# Install and run the tests (the command CI runs).
test: install
	$(PY) -m pytest -q

bench: compile
	$(PY) -m ahmpc.tools.bench

# The same on CasADi's VM instead of the compiled NLP functions (reports/bench/mpc_vm.json).
bench-vm: install
	$(PY) -m ahmpc.tools.bench --no-jit

# Every stage with tiny budgets, in a scratch copy; committed results are untouched.
quick: install
	$(PY) -m ahmpc.tools.quick --dir "$(QUICK_DIR)"
