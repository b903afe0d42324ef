# One-command set-up, tests, the main job and the benchmarks. Everything lands in .venv.
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
OUT ?= out/demo

.PHONY: setup test lint demo sim bench colcon clean

setup: $(STAMP)

$(STAMP): requirements.txt requirements-dev.txt setup.py
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -r requirements-dev.txt
	$(PY) -m pip install --quiet --no-deps --no-build-isolation -e .
	touch $(STAMP)

lint: setup
	$(VENV)/bin/ruff check frontier_tree_explorer test bench

test: lint
	$(PY) -m pytest -q -W error

demo: setup
	$(VENV)/bin/frontier-tree-demo --out $(OUT)

sim: setup
	$(VENV)/bin/frontier-tree-sim --map hall --strategy bfs --out out/sim

bench: setup
	$(PY) bench/run_all.py

colcon: setup
	PATH=$(abspath $(VENV))/bin:$$PATH $(VENV)/bin/colcon build --base-paths . \
	  --build-base build --install-base install --event-handlers console_direct-
	test -x install/frontier_tree_explorer/lib/frontier_tree_explorer/explorer

clean:
	rm -rf build install log out .pytest_cache
