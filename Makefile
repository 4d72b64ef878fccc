# Quick start: `make demo` (sets up .venv and flies the default scenario), `make test`.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test test-suite test-compose lint paper bench clean sysdeps

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[all,dev]'
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/rigidswarm run examples/demo.toml --out runs/demo
	@echo "replay: $(BIN)/rerun runs/demo/run.rrd"

# nftables and iproute2 for the network-namespace tests, Debian's chromium for the live-view
# browser test (root only; the tests skip without them).
sysdeps:
	@if ! command -v nft >/dev/null 2>&1 && [ "$$(id -u)" = 0 ]; then \
	  (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq nftables iproute2 >/dev/null) \
	  || echo "nftables not installed: the network-namespace tests will skip"; fi
	@if [ ! -x /usr/bin/chromium ] && [ "$$(id -u)" = 0 ]; then \
	  (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null) \
	  || echo "chromium not installed: the headless-browser test of the live view will skip"; fi

# Four pytest-xdist workers on the 2 cores: most tests wait on real processes flying in real
# time (at -n 4 the suite keeps 1.8 cores busy: 1,046 CPU s in 581 s); worksteal evens out the
# long multi-process tests. The compose tests come after it: run side by side (make -j2) they
# took the load to 22 and three real-time tests failed.
test: $(STAMP) sysdeps
	$(BIN)/ruff check .
	@$(MAKE) --no-print-directory test-suite test-compose

test-suite: $(STAMP)
	$(BIN)/python -m pytest -q -n 4 --dist worksteal --durations=15 --ignore=tests/test_docker.py

# The compose files in real containers (tests/test_docker.py): installs Docker and compose v2
# where it can (root with apt), starts dockerd if none runs (and stops it after), builds the
# images (base from Debian packages when no registry can be reached); else one line says why not.
test-compose: $(STAMP)
	@reason=$$(docker/engine.sh ensure) || { echo "compose tests skipped: $$reason"; exit 0; }; \
	trap 'docker/engine.sh stop' EXIT; trap 'exit 130' INT TERM; \
	base=$$(docker/engine.sh base) && index=$$(PYTHON=$(BIN)/python docker/engine.sh index) && \
	RIGIDSWARM_BASE=$$base RIGIDSWARM_INDEX_URL=$$index $(BIN)/python -m pytest -q tests/test_docker.py

paper: $(STAMP)
	$(BIN)/rigidswarm paper --out runs/paper

lint: $(STAMP)
	$(BIN)/ruff check .

clean:
	rm -rf runs .pytest_cache

# Benchmarks (not tests): each prints a table and writes JSON to benchmarks/results/.
bench: $(STAMP)
	$(BIN)/python benchmarks/designer_scaling.py
	$(BIN)/python benchmarks/swarm_scaling.py
	$(BIN)/python benchmarks/trust_latency.py
	$(BIN)/python benchmarks/faults.py
	$(BIN)/python benchmarks/codec.py
