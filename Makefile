# ahmpc: every entry point of the study. See README.md.
PY ?= .venv/bin/python
# threads: one per process, set by `import ahmpc` (ahmpc.pin_threads, the only place)
export MPLBACKEND := Agg
# scratch folder of `make quick`: one per project (override: make quick QUICK_DIR=...)
QUICK_DIR ?= $(or $(TMPDIR),/tmp)/ahmpc-quick-$(notdir $(CURDIR))-$(shell printf '%s' '$(CURDIR)' | sha256sum | cut -c1-8)
# dvc stage commands call `python`: the project's venv
export PATH := $(CURDIR)/.venv/bin:$(PATH)

.PHONY: install compile study test bench bench-vm quick clean-quick recordings

.venv/bin/python:
	python3.11 -m venv .venv || python3 -m venv .venv

# The install runs when pyproject.toml or this Makefile changed since the last one (the stamp
# .venv/.installed, ignored by git with .venv/), so `make test` and `make quick` start at once.
install: .venv/.installed
	@:

.venv/.installed: pyproject.toml Makefile | .venv/bin/python
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q "torch==2.13.0"
	$(PY) -m pip install -q -e ".[dev]"
	$(PY) -m dvc config core.analytics false
	@touch $@

# Compile the NLP functions of every horizon into this machine's cache (once; later a check).
compile: install
	exec $(PY) -m ahmpc.tools.compile_mpc

# Wall time of one step of `make study`, appended to reports/timings/make_study.jsonl (one line
# per step and invocation, so a resumed study keeps the time of its earlier runs). $(1) step,
# $(2) command; the compile line counts the libraries in the cache before it ran. The CPU model
# and its SIMD flags are recorded too: floating-point results differ between CPU kinds
# (docs/evidence/machine_spread.md). The command runs in the background of the
# recipe's shell with SIGINT at its default action (a shell starts background commands with it
# ignored): Ctrl-C or a terminal's hangup reaches it with the rest of the process group, and the
# shell only waits for it. SIGTERM, which make passes on to the shell alone, the shell forwards
# (a foreground command would not hear it). Either way the command hears one stop signal, and
# the step's line records its exit status: 128 + signal for a command the signal ended, 255 for
# `dvc repro` after Ctrl-C (dvc ignores SIGINT while its stage runs and reports its failure).
JIT_CACHE = $(or $(AHMPC_JIT_CACHE),$(or $(XDG_CACHE_HOME),$(HOME)/.cache)/ahmpc/jit)
define timed
	@mkdir -p reports/timings; libs=$$(ls "$(JIT_CACHE)" 2>/dev/null | grep -c '\.so$$'); \
	cpu=$$(grep -m1 '^model name' /proc/cpuinfo 2>/dev/null | cut -d: -f2 | sed 's/^ *//'); \
	simd=$$(grep -m1 '^flags' /proc/cpuinfo 2>/dev/null | tr ' ' '\n' | grep -x -E 'fma|avx2|avx512f' | sort | tr '\n' ' ' | sed 's/ $$//'); \
	start=$$(date -u +%FT%TZ); s=$$(date +%s.%N); env --default-signal=INT,QUIT $(2) & pid=$$!; rc=; \
	trap 'wait $$pid; rc=$$?' INT HUP; trap 'kill -TERM $$pid 2>/dev/null; wait $$pid; rc=$$?' TERM; \
	wait $$pid; rc=$${rc:-$$?}; trap - INT TERM HUP; e=$$(date +%s.%N); \
	printf '{"step": "%s", "started": "%s", "wall_s": %s, "exit": %d, "commit": "%s", "cpus": %s, "cpu_model": "%s", "cpu_simd": "%s", "cached_libraries_before": %s}\n' \
	  "$(1)" "$$start" "$$(awk "BEGIN {print $$e - $$s}")" $$rc "$$(git rev-parse HEAD 2>/dev/null)" \
	  "$$(nproc)" "$$cpu" "$$simd" "$$libs" >> reports/timings/make_study.jsonl; exit $$rc
endef

# Install and reproduce every result of the study (paper scale); `make study STAGES=ablations`
# reproduces up to a stage. The params are checked before dvc runs anything. AHMPC_RERUN_STUDY=1
# lets the stages run where dvc.lock records outputs this clone does not have; a bare
# `dvc repro` there stops with one line instead (ahmpc.runtime.cli).
# Single commands are `exec`ed: a signal make sends to the recipe reaches the command itself.
STAGES ?=
study: export AHMPC_RERUN_STUDY := 1
study:
	$(call timed,install,$(MAKE) --no-print-directory install)
	$(call timed,compile,$(MAKE) --no-print-directory compile)
	exec $(PY) -m ahmpc.config --check --params params.yaml
	$(call timed,$(strip dvc_repro $(STAGES)),.venv/bin/dvc repro $(STAGES))

# Install and run the tests (the command CI runs).
test: install
	exec $(PY) -m pytest -q

bench: compile
	exec $(PY) -m ahmpc.tools.bench

# The same on CasADi's VM instead of the compiled NLP functions (reports/bench/<machine kind>/mpc_vm.json).
bench-vm: install
	exec $(PY) -m ahmpc.tools.bench --no-jit

# Every stage with tiny budgets, in a scratch copy; committed results are untouched.
quick: install
	exec $(PY) -m ahmpc.tools.quick --dir "$(QUICK_DIR)"

# The test episodes of every policy again from the committed models (models/), without training:
# the rerun recordings under data/recordings/ and the step tables the notebooks read, checked
# against the committed episode rows (ahmpc.tools.recordings).
recordings: install
	exec $(PY) -m ahmpc.tools.recordings
