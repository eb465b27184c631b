# controlmat: `make demo` and `make test` do all the set-up on a fresh clone.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed-stamp
NODE_STAMP := node_modules/.installed-stamp
PYTEST_ARGS ?=
# TORCH_INDEX=https://download.pytorch.org/whl/cpu installs torch from that index first
# (PyTorch's CPU-only wheels: a much smaller environment than PyPI's CUDA build).
TORCH_INDEX ?=

.PHONY: demo test bench lint setup clean blender-addon

setup: $(STAMP) $(NODE_STAMP)

# The virtual environment is rebuilt only when pyproject.toml changes.
$(STAMP): pyproject.toml
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	@if [ -n "$(TORCH_INDEX)" ]; then $(PY) -m pip install --disable-pip-version-check -q torch --index-url "$(TORCH_INDEX)"; fi
	$(PY) -m pip install --disable-pip-version-check -q -e '.[dev]'
	@touch $@

# JavaScript from the lockfile: the glTF validator (tests) and three.js (the web app's 3D
# preview, copied into the package's static folder so that an installed package serves it).
VENDOR := src/controlmat/app/static/vendor/three
$(NODE_STAMP): package.json package-lock.json
	@if command -v npm >/dev/null 2>&1; then \
		npm ci --no-audit --no-fund --loglevel=error && \
		rm -rf $(VENDOR) && mkdir -p $(VENDOR)/build $(VENDOR)/examples/jsm/controls $(VENDOR)/examples/jsm/loaders $(VENDOR)/examples/jsm/libs && \
		cp node_modules/three/build/three.module.js node_modules/three/build/three.core.js $(VENDOR)/build/ && \
		cp node_modules/three/examples/jsm/controls/OrbitControls.js $(VENDOR)/examples/jsm/controls/ && \
		cp node_modules/three/examples/jsm/loaders/EXRLoader.js $(VENDOR)/examples/jsm/loaders/ && \
		cp node_modules/three/examples/jsm/libs/fflate.module.js $(VENDOR)/examples/jsm/libs/ && \
		cp node_modules/three/LICENSE $(VENDOR)/ && touch $@; \
	else echo "npm not found: the glTF validator tests skip and the web app has no 3D preview"; fi

demo: setup
	$(VENV)/bin/controlmat demo -o demo_out

test: setup
	$(PY) -m pytest $(PYTEST_ARGS)

# Reruns every benchmark and rewrites its tables in docs/benchmarks.md (long: about an hour).
bench: setup
	$(PY) bench/update_docs.py

# The Blender add-on as the zip Blender installs (Preferences > Add-ons > Install).
blender-addon:
	$(PYTHON) blender/build.py dist/controlmat_blender.zip

lint: setup
	$(VENV)/bin/ruff check src tests

clean:
	rm -rf $(VENV) node_modules demo_out .pytest_cache $(VENDOR) dist
