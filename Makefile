# The two commands a newcomer needs: `make demo` and `make test`. Each creates .venv if missing
# and installs into it the exact versions that constraints.txt pins (the tools as well as the
# libraries), so that every clone runs what CI ran.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
PINS := constraints.txt
EXTRAS := test,ulog,campaign,bags,live
# pytest-xdist's workers: two suit a 2-core machine; `make test WORKERS=0` runs in one process.
# worksteal: an idle worker takes tests queued for the other, so that no long test is left at the end.
WORKERS ?= 2

.PHONY: demo test lint bench check-latest clean

# --no-compile: pip would byte-compile every module of every package (half of the install's time);
# Python compiles those a run imports, once, when it first imports them.
$(STAMP): pyproject.toml $(PINS)
	test -d $(VENV) || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --no-compile --constraint $(PINS) pip setuptools wheel
	$(BIN)/python -m pip install --quiet --no-compile --constraint $(PINS) --build-constraint $(PINS) -e ".[$(EXTRAS)]"
	touch $(STAMP)

# `qukf compile` fills numba's cache on every core, once for the sources of the day (it returns
# at once when the cache is warm); the run that follows then reads every kernel from disk.
demo: $(STAMP)
	$(BIN)/qukf compile --for demo
	$(BIN)/qukf demo

lint: $(STAMP)
	$(BIN)/ruff check src tests tools
	$(BIN)/mypy src

# mypy (one core) runs beside `qukf compile` (its output printed after), and a failure of either
# fails the target. pytest exits 5 when it collected no tests: that is a failure, never a pass.
test: $(STAMP)
	$(BIN)/ruff check src tests tools
	$(BIN)/mypy src > $(VENV)/mypy.log 2>&1 & typing=$$!; \
	$(BIN)/qukf compile --for all; compiled=$$?; \
	wait $$typing; typed=$$?; cat $(VENV)/mypy.log; \
	if [ $$typed -ne 0 ]; then echo "make test: mypy failed" >&2; exit 1; fi; exit $$compiled
	$(BIN)/python -m pytest -q -n $(WORKERS) --dist worksteal; rc=$$?; \
	if [ $$rc -eq 5 ]; then echo "make test: pytest collected no tests" >&2; exit 1; fi; exit $$rc

bench: $(STAMP)
	$(BIN)/python -m pip install --quiet --constraint $(PINS) -e ".[test,bench]"
	$(BIN)/qukf bench --json results/bench.json

# Lint and tests against the newest releases of every tool and library, in a venv of its own
# (with its own numba cache), to catch drift before it breaks a clean clone. Not part of `make test`.
LATEST := .venv-latest
check-latest:
	test -d $(LATEST) || $(PY) -m venv $(LATEST)
	$(LATEST)/bin/python -m pip install --quiet --upgrade pip
	$(LATEST)/bin/python -m pip install --quiet --upgrade --upgrade-strategy eager -e ".[$(EXTRAS)]"
	$(LATEST)/bin/python -m pip list --format=freeze | grep -iE '^(ruff|mypy|pytest|pytest-xdist|hypothesis|numpy|numba)=='
	$(LATEST)/bin/ruff check src tests tools
	$(LATEST)/bin/mypy src
	NUMBA_CACHE_DIR=$(LATEST)/numba-cache $(LATEST)/bin/qukf compile --for all
	QUKF_UNPINNED=1 NUMBA_CACHE_DIR=$(LATEST)/numba-cache $(LATEST)/bin/python -m pytest -q -n $(WORKERS); rc=$$?; \
	if [ $$rc -eq 5 ]; then echo "make check-latest: pytest collected no tests" >&2; exit 1; fi; exit $$rc

clean:
	rm -rf $(VENV) $(LATEST) results .pytest_cache .mypy_cache .ruff_cache
