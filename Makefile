# controlmat: `make demo` and `make test` do all the set-up on a fresh clone.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed-stamp
NODE_STAMP := node_modules/.installed-stamp
PYTEST_ARGS ?=

.PHONY: demo test bench lint setup clean

setup: $(STAMP) $(NODE_STAMP)

# The virtual environment is rebuilt only when pyproject.toml changes.
$(STAMP): pyproject.toml
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --disable-pip-version-check -q -e '.[dev]'
	@touch $@

# JavaScript tools (the glTF validator; later the web app's three.js) from the lockfile.
$(NODE_STAMP): package.json package-lock.json
	@if command -v npm >/dev/null 2>&1; then \
		npm ci --no-audit --no-fund --loglevel=error && touch $@; \
	else echo "npm not found: the glTF validator tests will be skipped"; fi

demo: setup
	$(VENV)/bin/controlmat demo -o demo_out

test: setup
	$(PY) -m pytest $(PYTEST_ARGS)

bench: setup
	@if ls bench/*.py >/dev/null 2>&1; then for b in bench/*.py; do $(PY) $$b || exit 1; done; \
	else echo "no benchmarks yet"; fi

lint: setup
	$(VENV)/bin/ruff check src tests

clean:
	rm -rf $(VENV) node_modules demo_out .pytest_cache
