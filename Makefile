# AffordGen. On a fresh Debian 12 machine:  make demo   (the main job)   and   make test   (the test suite).
# Both set up whatever is missing first (scripts/setup.sh; a no-op within a second when nothing changed).
# See docs/install.md for what setup installs and why.

SHELL := /bin/bash
.SHELLFLAGS := -eu -o pipefail -c
.DEFAULT_GOAL := help

VENV ?= .venv
PY := $(VENV)/bin/python
# Nothing to source: setup writes a start-up hook into the venv (affordgen_ops/runtime_env.py), so every
# $(VENV)/bin/ command finds the software Vulkan device and DAGSTER_HOME=.dagster_home by itself.
PYTEST_ARGS ?=
DEV_PORT ?= 3000
# make demo FULL=1: every mesh of the library, 10 poses each (hours on 2 cores) instead of the small plan.
DEMO_ARGS ?= $(if $(FULL),--full)

.PHONY: help setup demo test dev lint lock bench clean distclean

help:
	@echo "make demo       the main job: $(VENV)/bin/affordgen pipeline demo (sources, demonstrations, later stages;"
	@echo "                a summary table at the end; ~15 min on 2 cores). make demo FULL=1: the whole library"
	@echo "make test       run the test suite (pytest -q; extra arguments: PYTEST_ARGS='-k mesh')"
	@echo "make setup      install what is missing (system packages, $(VENV), Vulkan); no-op when up to date"
	@echo "make dev        Dagster UI on http://127.0.0.1:$(DEV_PORT) (bound to localhost only)"
	@echo "make lint       ruff check"
	@echo "make lock       regenerate requirements/lock.txt (every package pinned with hashes) from pyproject.toml"
	@echo "make bench      run every benchmarks/*.py (each prints a markdown table)"
	@echo "make clean      remove caches and build leftovers (keeps $(VENV), .vulkan, .dagster_home, storage)"
	@echo "make distclean  clean, and also remove $(VENV) and .vulkan (the next make sets them up again)"

# make setup FORCE=1: re-check and re-install everything even when the stamps match.
setup:
	@VENV=$(VENV) scripts/setup.sh $(if $(FORCE),--force)

demo: setup
	$(VENV)/bin/affordgen pipeline demo $(DEMO_ARGS)

# pytest's exit status is make's: 0 passed, 1 failures, 5 no tests collected (a failure too).
test: setup
	@rc=0; $(PY) -m pytest -q $(PYTEST_ARGS) || rc=$$?; \
	if [ $$rc -eq 5 ]; then echo "make test: pytest collected no tests (exit 5)" >&2; \
	elif [ $$rc -ne 0 ]; then echo "make test: pytest exited $$rc" >&2; fi; exit $$rc

dev: setup
	$(VENV)/bin/dagster dev -w workspace.yaml --host 127.0.0.1 --port $(DEV_PORT)

lint: setup
	$(VENV)/bin/ruff check .

# Needs the network (PyPI) and pip's find-links with the CPU torch wheel; see scripts/lock.sh.
lock:
	scripts/lock.sh

bench: setup
	@rc=0; found=0; \
	for f in benchmarks/*.py; do \
		[ -e "$$f" ] || continue; \
		case "$$(basename "$$f")" in _*) continue;; esac; \
		found=1; echo "## $$f"; \
		nice $(PY) "$$f" || { echo "make bench: $$f failed" >&2; rc=1; }; \
	done; \
	[ $$found -eq 1 ] || echo "make bench: no benchmarks/*.py yet"; exit $$rc

clean:
	rm -rf .pytest_cache .ruff_cache build dist ./*.egg-info
	find . -path ./$(VENV) -prune -o -path ./.vulkan -prune -o -name __pycache__ -type d -print0 | xargs -0 rm -rf

distclean: clean
	rm -rf $(VENV) .vulkan
