# Two commands on a fresh machine: `make demo` and `make test`.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test test-fast test-all lint setup clean reference bench

setup: $(STAMP)

$(STAMP): requirements.lock pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --disable-pip-version-check -r requirements.lock
	$(BIN)/python -m pip install --quiet --disable-pip-version-check --no-deps -e .
	touch $(STAMP)

demo: $(STAMP)
	mkdir -p out
	$(BIN)/spectralgrad render configs/room.toml -o out/room.png
	$(BIN)/spectralgrad render configs/fluorescence.toml -o out/fluorescence.png
	$(BIN)/spectralgrad render configs/uv_paper.toml -o out/uv_paper.png

# The tests are independent (each writes under its own tmp_path), so they run in
# one worker per core (pytest-xdist); `make test PYTEST_WORKERS=0` runs them in
# this process alone.
PYTEST_WORKERS ?= auto

test: $(STAMP)
	$(BIN)/python -m pytest -n $(PYTEST_WORKERS)

# The loop while editing: the suite without the tests marked slow (renders, fits,
# gradients, subprocesses; tests/conftest.py), under 2 minutes on 2 cores.
test-fast: $(STAMP)
	$(BIN)/python -m pytest -n $(PYTEST_WORKERS) -m "not slow and not expensive"

test-all: $(STAMP)
	$(BIN)/python -m pytest -n $(PYTEST_WORKERS) -m ""

lint: $(STAMP)
	$(BIN)/ruff check spectralgrad tests experiments
	$(BIN)/ruff format --check spectralgrad tests experiments

clean:
	rm -rf $(VENV) out experiments/out

reference: $(STAMP)
	$(BIN)/python -c "from spectralgrad.config.schema import update_reference; update_reference('docs/config.md')"

bench: $(STAMP)
	$(BIN)/python -m experiments.bench_render configs/room.toml
