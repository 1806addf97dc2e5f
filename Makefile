# Two commands on a fresh machine: `make run` (service + demo mission + mock fleet) and `make test`.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: install run test test-sitl test-slow bench lint typecheck clean chromium

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e ".[dev]"
	touch $(STAMP)

install: $(STAMP)

lint: $(STAMP)
	$(BIN)/ruff check planner gcs sitl_mocks tests bench

typecheck: $(STAMP)
	$(BIN)/mypy --strict planner gcs sitl_mocks bench

test: $(STAMP) lint typecheck chromium
	$(BIN)/pytest
	@$(MAKE) --no-print-directory test-sitl

# The tests against the real autopilots (tests/sitl, marker sitl; builds from ARDUPILOT_SITL / PX4_SITL,
# skipped with one loud line where missing, a failure under REQUIRE_SITL=1). PX4 binds every interface,
# so they run in a private network namespace of their own (loopback only); where none can be made the
# ArduCopter tests still run and PX4's are skipped. pytest's exit 5 (nothing collected) passes unless
# REQUIRE_SITL=1. The long SITL runs (marker slow: the 4-vehicle fleet flight, about 10 min) are left out
# unless asked for: make test-sitl SITL_MARK=sitl.
SITL_MARK ?= sitl and not slow
SITL_PYTEST := $(BIN)/pytest -m "$(SITL_MARK)" tests/sitl
test-sitl: $(STAMP)
	@if unshare --net true 2>/dev/null; then ns="unshare --net"; \
	elif unshare --user --map-root-user --net true 2>/dev/null; then ns="unshare --user --map-root-user --net"; \
	else ns=""; echo "WARNING: no private network namespace (unshare --net): the PX4 SITL tests will be SKIPPED"; fi; \
	if [ -n "$$ns" ]; then $$ns sh -c 'ip link set lo up 2>/dev/null; exec $(SITL_PYTEST)'; else $(SITL_PYTEST); fi; rc=$$?; \
	if [ $$rc -eq 5 ]; then \
	  if [ "$${REQUIRE_SITL:-0}" != 0 ]; then echo "REQUIRE_SITL=1 but no sitl test was collected"; exit 1; fi; exit 0; \
	fi; exit $$rc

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
