# Two commands on a fresh machine: `make run` (service + demo mission + mock fleet) and `make test`.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: install run test test-slow bench lint typecheck clean chromium

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e ".[dev]"
	touch $(STAMP)

install: $(STAMP)

lint: $(STAMP)
	$(BIN)/ruff check planner gcs sitl_mocks tests bench

typecheck: $(STAMP)
	$(BIN)/mypy --strict planner gcs

test: $(STAMP) lint typecheck chromium
	$(BIN)/pytest

test-slow: $(STAMP) chromium
	$(BIN)/pytest -m slow

# Headless Chromium for the viewer test and wrk for bench/service_load (Debian packages); where they
# cannot be installed the viewer test skips with a loud message.
chromium:
	@command -v chromium >/dev/null && command -v wrk >/dev/null || \
	  { apt-get update -qq && apt-get install -y -qq chromium wrk >/dev/null; } || \
	  echo "WARNING: could not install chromium / wrk: the viewer test will be SKIPPED"

bench: $(STAMP) chromium
	$(BIN)/python -m bench.run_all

run: $(STAMP)
	$(BIN)/python -m gcs.demo

clean:
	rm -rf $(VENV) .mypy_cache .ruff_cache .pytest_cache
