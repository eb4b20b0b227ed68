# Two commands from a fresh clone: `make demo` and `make test` (each installs what it needs).
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
# axe-core for the accessibility tests, pinned in tests/package-lock.json (npm ci, no download
# at test time). Without npm those tests skip locally (and fail in CI, which installs npm).
AXE := tests/node_modules/axe-core/axe.min.js

.PHONY: install demo test lint bench sample clean

# The locked releases (docs/install.md): a fresh clone installs what CI tested.
LOCK := requirements/lock.txt
PIP_VERSION := 26.3.1
UV_VERSION := 0.13.15

.PHONY: lock

# Idempotent: reinstalls only when pyproject.toml or the lock changed since the last install.
# The lock is a constraints file: every package, SUMO's included, comes at its locked release.
install: $(STAMP) $(AXE)

$(STAMP): pyproject.toml $(LOCK)
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet pip==$(PIP_VERSION)
	$(BIN)/python -m pip install --quiet -c $(LOCK) -e ".[test,sim,scale]"
	$(BIN)/tdbm doctor
	touch $(STAMP)

# Re-resolve the lock from pyproject.toml's ranges (newest releases that satisfy them), with
# uv at a pinned release; then `make install` and `make test`, and commit both files together.
lock:
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet uv==$(UV_VERSION)
	$(BIN)/uv pip compile pyproject.toml --extra test --extra sim --extra scale \
	  --python-version 3.11 --python-platform x86_64-unknown-linux-gnu \
	  --no-emit-package tdbm --custom-compile-command "make lock" -o $(LOCK)

$(AXE): tests/package.json tests/package-lock.json
	@if command -v npm >/dev/null 2>&1; then \
	  npm ci --prefix tests --no-audit --no-fund --ignore-scripts --loglevel=error && touch $(AXE); \
	else echo "npm not found: the axe-core accessibility tests will skip"; fi

demo: install
	$(BIN)/tdbm demo

test: install
	$(BIN)/ruff check .
	$(BIN)/python -m pytest

# mypy with the configuration in pyproject.toml ([tool.mypy]; ~20 s cold, ~2 s from its cache);
# lint-imports checks the import contracts of [tool.importlinter] (docs/architecture.md; < 1 s).
lint: install
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/mypy
	$(BIN)/lint-imports --no-logo

# Regenerate the committed SUMO sample traffic and its figure (needs the `sim` extra; ~10 s).
sample: install
	$(BIN)/tdbm simulate-traffic --out analysis/data/sample_traffic.txt.gz --minutes 8 --seed 0
	$(BIN)/tdbm traffic-figure --out docs/figures/sample_traffic_features.png

bench: install
	for b in bench/*.py; do $(BIN)/python $$b || exit 1; done

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache build *.egg-info tests/node_modules
