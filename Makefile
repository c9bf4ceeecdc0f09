# Quick start: `make bench` runs the main job (dolc-bench), `make test` the whole test suite.
# Both create .venv with pip (CPU torch pinned below for this machine) on first use.
PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin
# CPU build available from local disk here; override elsewhere, e.g. TORCH_SPEC="torch>=2.3".
TORCH_SPEC ?= torch==2.13.0

.PHONY: install test test-all typecheck bench reproduce demo speed clean docs-tables quickstart

$(BIN)/.installed: pyproject.toml
	@echo "== make: creating $(VENV) (first use only)"
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	@echo "== make: installing $(TORCH_SPEC) (the CPU build; override with TORCH_SPEC=...)"
	$(BIN)/pip install -q "$(TORCH_SPEC)"
	@echo "== make: installing dolc_gym[dev] editable: numpy, scipy, numba, gymnasium, pandas, torch,"
	@echo "   pillow, stable-baselines3, matplotlib, ray, pytest, hypothesis, moviepy (1.5-2 min)"
	$(BIN)/pip install -q -e ".[dev]"
	@echo "== make: compiling the simulation kernels once (cached by numba)"
	$(BIN)/python -c "import dolc_gym.warmup as w; w.compile_kernels()"
	touch $@

install: $(BIN)/.installed

test: $(BIN)/.installed
	$(BIN)/python -m pytest -q

test-all: $(BIN)/.installed
	$(BIN)/python -m pytest -q -m "slow or not slow"

# static type check (configuration in pyproject.toml, [tool.mypy]); CI runs it after `make test`
typecheck: $(BIN)/.installed
	$(BIN)/mypy dolc_gym

bench: $(BIN)/.installed
	$(BIN)/dolc-bench --overwrite

reproduce: $(BIN)/.installed
	$(BIN)/python -m bench.reproduce

demo: $(BIN)/.installed
	$(BIN)/python -m bench.demo

speed: $(BIN)/.installed
	$(BIN)/pip install -q -e ".[speed]"
	$(BIN)/python benchmarks/env_speed.py
	$(BIN)/python benchmarks/speed_suite.py

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache

# regenerate every result table of README.md, train/README.md, docs/tasks.md and docs/reproduce.md from the committed code, and the
# figures blocks of README.md and docs/install.md from docs/measurements/ (bench/docs_tables.py; the race block takes ~30 min on
# 2 cores); `make docs-tables TABLES=reproduce` for some, `TABLES=quickstart` for the quick-start timings alone
docs-tables: $(BIN)/.installed
	$(BIN)/python -m bench.docs_tables $(TABLES)

# time make install, make bench and make test from a fresh clone of HEAD into docs/measurements/quickstart-quiet.json
# (BUSY=1: beside a busy process, quickstart-busy.json); bench/quickstart.py, ~15 min; then make docs-tables TABLES=quickstart
quickstart: $(BIN)/.installed
	$(BIN)/python -m bench.quickstart $(if $(BUSY),--busy)
