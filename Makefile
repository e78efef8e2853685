# unicve-sim: `make demo` renders the main demo; `make test` runs the test suite.
PY ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
export MUJOCO_GL ?= egl
export PYOPENGL_PLATFORM ?= egl

.PHONY: install install-distributed demo test lint bench clean

install: $(STAMP)

$(STAMP): pyproject.toml
	@test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet torch==2.13.0
	$(BIN)/pip install --quiet -e '.[dev]'
	@touch $(STAMP)

# the optional Ray backend of `unicve-sim train` (docs/distributed.md)
install-distributed: install
	$(BIN)/pip install --quiet -e '.[dev,distributed]'

demo: install
	$(BIN)/unicve-sim demo --out out/demo

test: install
	$(BIN)/python -m pytest -q

lint: install
	$(BIN)/ruff check unicve_sim tasks agents tests bench

bench: install
	$(BIN)/pip install --quiet -e '.[dev,bench]'
	$(BIN)/unicve-sim bench --json docs/bench/latest.json

clean:
	rm -rf $(VENV) out .pytest_cache
