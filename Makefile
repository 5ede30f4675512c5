# The two commands a newcomer needs: `make demo` and `make test`. Each creates .venv if missing.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test lint bench clean

$(STAMP): pyproject.toml
	test -d $(VENV) || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e ".[test,ulog,campaign]"
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/qukf demo

lint: $(STAMP)
	$(BIN)/ruff check src tests
	$(BIN)/mypy src

# pytest exits 5 when it collected no tests: that is a failure, never a pass.
test: lint
	$(BIN)/python -m pytest -q; rc=$$?; \
	if [ $$rc -eq 5 ]; then echo "make test: pytest collected no tests" >&2; exit 1; fi; exit $$rc

bench: $(STAMP)
	$(BIN)/python -m pip install --quiet -e ".[test,bench]"
	$(BIN)/qukf bench --json results/bench.json

clean:
	rm -rf $(VENV) results .pytest_cache .mypy_cache .ruff_cache
