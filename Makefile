# Two commands do all set-up on a fresh machine: `make demo` and `make test`.
# Both bootstrap .venv from the hash-pinned lock file (uv, see docs/dependencies.md).
SHELL := /bin/bash
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
UV := $(VENV)/bin/uv
STAMP := $(VENV)/.installed
PYTEST_ARGS ?=

.PHONY: install system-deps demo test lint lock clean

install: $(STAMP) system-deps

$(STAMP): requirements.lock requirements-bootstrap.txt pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(VENV)/bin/pip install --quiet --disable-pip-version-check --require-hashes --no-deps -r requirements-bootstrap.txt
	$(UV) pip sync --quiet --python $(PY) --require-hashes requirements.lock
	$(UV) pip install --quiet --python $(PY) --no-deps -e .
	touch $@

# Headless rendering needs an EGL (or OSMesa) library; Debian's packages, installed only if missing.
system-deps:
	@if ! ldconfig -p | grep -q 'libEGL.so.1'; then \
	  echo "installing Mesa EGL for headless rendering"; \
	  apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libegl1 libgl1-mesa-dri libosmesa6 >/dev/null; \
	fi

demo: install
	$(VENV)/bin/d2c demo --out demo-out

test: install
	$(PY) -m pytest -q $(PYTEST_ARGS)

lint: install
	$(VENV)/bin/ruff check .

# Regenerate the lock after editing pyproject.toml dependencies.
lock: $(STAMP)
	$(UV) pip compile --quiet --python-version 3.11 --extra dev --generate-hashes pyproject.toml -o requirements.lock

clean:
	rm -rf $(VENV) .pytest_cache demo-out
