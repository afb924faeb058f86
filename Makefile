# empc-gen: `make demo` runs the main job, `make test` the test suite.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test test-fast lint bench fuzz clean deps

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip

$(STAMP): $(BIN)/python pyproject.toml
	$(BIN)/python -m pip install -q -e '.[dev]'
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/empc-gen info examples/paper.toml
	$(BIN)/empc-gen verify examples/paper.toml -n 1000
	rm -rf build/demo && mkdir -p build/demo
	$(BIN)/empc-gen build examples/paper.toml -o build/demo/controller
	$(BIN)/empc-gen sim examples/paper.toml -o build/demo/flight
	$(BIN)/empc-gen sim examples/paper_fixed.toml -o build/demo/flight_fixed
	$(BIN)/empc-gen sim examples/paper_offset_free.toml -o build/demo/flight_offset_free
	@echo "C controller: build/demo/controller/  flight report: build/demo/flight/metrics.json  plots: build/demo/flight/*.png  (fixed point: build/demo/flight_fixed/, offset-free: build/demo/flight_offset_free/)"

deps:
	bash tools/deps.sh

# pytest-xdist: one worker per core, at most 4 (each worker solves the specs it needs).
# Bytecode is cached even where the environment turns it off (PYTHONDONTWRITEBYTECODE):
# every worker and every `python -m empc_gen` a test starts would compile the package anew.
TEST_WORKERS ?= auto
PYTEST := env -u PYTHONDONTWRITEBYTECODE $(BIN)/python -m pytest -q -n $(TEST_WORKERS) \
	--maxprocesses 4

test: $(STAMP) deps
	$(PYTEST)

test-fast: $(STAMP)
	$(PYTEST) -m "not slow"

lint: $(STAMP)
	$(BIN)/ruff check empc_gen tests bench
	$(BIN)/mypy

clean:
	rm -rf build dist *.egg-info .pytest_cache .mypy_cache .ruff_cache

bench: $(STAMP)
	$(BIN)/python bench/offline.py
	$(BIN)/python bench/sweep.py
	$(BIN)/python bench/offset_free.py
	$(BIN)/python bench/reference_sweep.py
	$(BIN)/python bench/three_d.py
	$(BIN)/python bench/crazyflie.py
	$(BIN)/python bench/limits.py
	$(BIN)/python bench/crazyflie_limits.py
	$(BIN)/python bench/online_host.py
	$(BIN)/python bench/cortex_m.py
	$(BIN)/python bench/report.py

fuzz: $(STAMP)
	bash bench/fuzz.sh
