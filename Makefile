# Everything a fresh machine needs is installed here, from nothing but Python.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test lint bench clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)

$(STAMP): $(BIN)/python pyproject.toml
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test]'
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/rehabpm experiment paper --out runs/paper

# Ruff first; then the tests whose results do not depend on time on two workers, and after
# them the wall-clock tests (real-time loops, rates, latencies, a browser) alone, with
# nothing else of the suite beside them (tests/suite.sh; either part failing fails).
# Bytecode is cached for the tests even where the environment sets PYTHONDONTWRITEBYTECODE:
# without it pytest rewrites and compiles every test module again in each of its processes
# (17 s instead of 7 s per collection here).
test: export PYTHONDONTWRITEBYTECODE =
test: $(STAMP)
	$(BIN)/ruff check src tests benchmarks examples
	bash tests/suite.sh $(BIN)/python

lint: $(STAMP)
	$(BIN)/ruff check src tests benchmarks examples
	$(BIN)/ruff format --check src tests benchmarks examples

bench: $(STAMP)
	$(BIN)/python benchmarks/bench_kinematics.py --out out/bench/kinematics.json
	$(BIN)/python benchmarks/bench_twin.py --out out/bench/twin.json
	$(BIN)/python benchmarks/bench_rt.py --out out/bench/rt.json
	$(BIN)/python benchmarks/bench_ros2.py --out out/bench/ros2.json
	$(BIN)/python benchmarks/bench_recording.py --out out/bench/recording.json
	$(BIN)/python benchmarks/bench_interaction.py --out out/bench/interaction.json
	$(BIN)/python benchmarks/bench_dynamics.py
	$(BIN)/python benchmarks/bench_controllers.py
	$(BIN)/python benchmarks/bench_canopen.py

clean:
	rm -rf $(VENV) out runs .pytest_cache .hypothesis
