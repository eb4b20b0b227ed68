# Two commands from a fresh clone: `make demo` and `make test` (each installs what it needs).
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: install demo test lint bench sample clean

# Idempotent: reinstalls only when pyproject.toml changed since the last install.
install: $(STAMP)

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e ".[test,sim,scale]"
	touch $(STAMP)

demo: install
	$(BIN)/tdbm demo

test: install
	$(BIN)/ruff check .
	$(BIN)/python -m pytest

lint: install
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

# Regenerate the committed SUMO sample traffic and its figure (needs the `sim` extra; ~10 s).
sample: install
	$(BIN)/tdbm simulate-traffic --out analysis/data/sample_traffic.txt.gz --minutes 8 --seed 0
	$(BIN)/tdbm traffic-figure --out docs/figures/sample_traffic_features.png

bench: install
	for b in bench/*.py; do $(BIN)/python $$b || exit 1; done

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache build *.egg-info
