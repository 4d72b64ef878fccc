# Quick start: `make demo` (sets up .venv and flies the default scenario), `make test`.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test lint paper bench clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/rigidswarm run examples/demo.toml --out runs/demo
	@echo "replay: $(BIN)/rerun runs/demo/run.rrd"

test: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/python -m pytest -q

paper: $(STAMP)
	$(BIN)/rigidswarm paper --out runs/paper

lint: $(STAMP)
	$(BIN)/ruff check .

clean:
	rm -rf runs .pytest_cache
