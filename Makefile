# stereogrid: `make demo` runs the main job, `make test` passes the tests.
# Every target bootstraps what it needs: uv (into .bootstrap/ when it is not on PATH) and the root
# .venv with every workspace package, built on the system python3 (uv never downloads a Python).

SHELL := /bin/bash
PYTHON ?= python3
UV := $(shell command -v uv 2>/dev/null || echo .bootstrap/bin/uv)
VENV := .venv
STAMP := $(VENV)/.synced
export UV_PYTHON_DOWNLOADS := never
export RERUN_ANALYTICS := 0

.PHONY: setup demo demo-fisheye test bench lint format proto clean

.bootstrap/bin/uv:
	$(PYTHON) -m venv .bootstrap
	.bootstrap/bin/pip install --quiet --disable-pip-version-check uv

$(STAMP): $(UV) pyproject.toml uv.lock proto/pyproject.toml geometry/pyproject.toml messages/pyproject.toml simd/pyproject.toml runtime/pyproject.toml cli/pyproject.toml pipeline/pyproject.toml $(wildcard services/*/pyproject.toml)
	$(UV) sync --locked --python $(PYTHON)
	@touch $(STAMP)

setup: $(STAMP)
	@$(VENV)/bin/stereogrid --help >/dev/null && echo "setup done: $(VENV)/bin/stereogrid"

demo: setup
	$(VENV)/bin/stereogrid demo

demo-fisheye: setup
	$(VENV)/bin/stereogrid demo --fisheye --out out/demo_fisheye

test: setup
	$(VENV)/bin/python -m pytest -q

bench: setup
	$(VENV)/bin/stereogrid bench bus --json

lint: setup
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .
	$(VENV)/bin/python proto/generate.py --check

format: setup
	$(VENV)/bin/ruff check --fix .
	$(VENV)/bin/ruff format .

proto: setup
	$(VENV)/bin/python proto/generate.py

clean:
	rm -rf out .pytest_cache .ruff_cache
