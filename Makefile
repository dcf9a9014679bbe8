# make run: serve the paper's study on http://127.0.0.1:8000 (SQLite under data/).
# make test: everything CI runs: venv, Python deps, Debian's chromium + postgresql, every test.

PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed-stamp
HOST ?= 127.0.0.1
PORT ?= 8000
PYTEST_ARGS ?=

.PHONY: setup run test test-fast lint bench-load clean

setup: $(STAMP)

# The stamp makes `make setup` a no-op until pyproject.toml changes.
$(STAMP): pyproject.toml
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --disable-pip-version-check -e '.[dev]'
	$(PY) scripts/warm_solver_cache.py
	@touch $(STAMP)

run: setup
	@echo "Participant URL: http://$(HOST):$(PORT)/?participant=try-1"
	@echo "Pilot runs (kept out of the results): the admin page's \"Create pilot link\""
	@echo "Admin page:      http://$(HOST):$(PORT)/admin  (login printed below on first start, or APP_ADMIN_PASSWORD)"
	$(PY) -m server --host $(HOST) --port $(PORT)

test: setup
	scripts/install_system_deps.sh
	$(PY) -m pytest $(PYTEST_ARGS)

# Everything except the slow fault-injection and full-run tests.
test-fast: setup
	$(PY) -m pytest -m "not slow" $(PYTEST_ARGS)

lint: setup
	$(VENV)/bin/ruff check solver server tests benchmarks scripts
	$(VENV)/bin/mypy

bench-load: setup
	$(PY) benchmarks/load.py

clean:
	rm -rf $(VENV) .pytest_cache .hypothesis
