# Entry points of the project; see README.md.  Every target creates the
# virtual environment .venv on first use (from environment.txt and pyproject.toml).

SHELL := /bin/bash
.SHELLFLAGS := -euo pipefail -c
.DEFAULT_GOAL := help

PYTHON3 ?= python3
VENV    := .venv
PY      := $(VENV)/bin/python
STAMP   := $(VENV)/.installed
KERNEL  := $(VENV)/share/jupyter/kernels/python3/kernel.json
HTML    := book/_build/html

# Tests and the build must never open a window, and notebooks must run on the
# venv's "python3" kernel even if the user has one of their own.
export MPLBACKEND := Agg
export JUPYTER_PREFER_ENV_PATH := 1
export JUPYTER_PATH := $(CURDIR)/$(VENV)/share/jupyter
export PYDEVD_DISABLE_FILE_VALIDATION := 1
# Selenium must use the Debian chromedriver, never download one.
export SE_AVOID_STATS := true
export SE_OFFLINE := true

.PHONY: help venv book test test-unit test-chapters test-browser validate-myst \
        browser-deps node lab bench clean

help:
	@echo "make book   - build the HTML book into $(HTML) (executes every chapter)"
	@echo "make test   - unit tests, chapters under nbval, book build, browser check, mystmd validation"
	@echo "make lab    - open the chapters in JupyterLab"
	@echo "make bench  - run benchmarks/run_all.py"
	@echo "parts of make test: test-unit test-chapters test-browser validate-myst"

venv: $(STAMP) $(KERNEL)

$(STAMP): environment.txt pyproject.toml
	@# Debian's own python3 needs python3-venv for this.
	test -x $(PY) || $(PYTHON3) -m venv $(VENV) || { \
	  SUDO=$$([ "$$(id -u)" = 0 ] || echo sudo); \
	  $$SUDO apt-get update -q; \
	  DEBIAN_FRONTEND=noninteractive $$SUDO apt-get install -y -q python3-venv; \
	  $(PYTHON3) -m venv --clear $(VENV); }
	$(PY) -m pip install --disable-pip-version-check -q -r environment.txt
	$(PY) -m pip install --disable-pip-version-check -q --no-deps -e .
	$(VENV)/bin/jupyter labextension list 2>&1 | grep jupytext >/dev/null
	touch $@

# The chapters' kernel "python3" is this venv's python.  MPLBACKEND=Agg above
# would hide every figure from the notebooks, so their kernel gets the inline
# backend instead (headless as well).
$(KERNEL): $(STAMP)
	$(PY) -m ipykernel install --sys-prefix --name python3 --display-name "Python 3" \
	  --env MPLBACKEND module://matplotlib_inline.backend_inline

# mystmd, pinned in package-lock.json; Debian's nodejs/npm if there is no npm.
node_modules/.package-lock.json: package.json package-lock.json
	@if ! command -v npm >/dev/null; then \
	  SUDO=$$([ "$$(id -u)" = 0 ] || echo sudo); \
	  $$SUDO apt-get update -q; \
	  DEBIAN_FRONTEND=noninteractive $$SUDO apt-get install -y -q nodejs npm; \
	fi
	npm ci --no-audit --no-fund --loglevel=error

node: node_modules/.package-lock.json

browser-deps:
	@if [ ! -x /usr/bin/chromium ] || [ ! -x /usr/bin/chromedriver ]; then \
	  echo "installing Debian chromium and chromium-driver"; \
	  SUDO=$$([ "$$(id -u)" = 0 ] || echo sudo); \
	  $$SUDO apt-get update -q; \
	  DEBIAN_FRONTEND=noninteractive $$SUDO apt-get install -y -q chromium chromium-driver; \
	fi

book: $(KERNEL)
	rm -rf $(HTML) book/_build/doctrees book/_build/jupyter_execute
	$(VENV)/bin/sphinx-build -W --keep-going -q -b html -c book -d book/_build/doctrees . $(HTML)
	@echo "book: $(HTML)/index.html"

# Each step fails the target on its own failure, pytest's "no tests" (exit 5)
# included; nothing here is piped or masked.
# Sequential even under make -j: the browser check needs the fresh book.
test: $(KERNEL)
	$(MAKE) --no-print-directory test-unit
	$(MAKE) --no-print-directory test-chapters
	$(MAKE) --no-print-directory book
	$(MAKE) --no-print-directory test-browser
	$(MAKE) --no-print-directory validate-myst
	@echo "make test: all steps passed"

test-unit: $(STAMP)
	$(PY) -m pytest tests/ --ignore=tests/browser

# tests/conftest.py is loaded as a plugin: it teaches nbval to read the
# chapters' MyST Markdown through jupytext.
test-chapters: $(KERNEL)
	$(PY) -m pytest -p tests.conftest --nbval-lax chapters/ book/errata.md

test-browser: $(STAMP) browser-deps
	BH_BROWSER_CHECK=1 $(PY) -m pytest tests/browser

validate-myst: $(STAMP) node
	$(PY) scripts/validate_myst.py

# .jupyter/labconfig makes the Markdown chapters open as Jupytext notebooks;
# added to, not replacing, the user's own Jupyter configuration.
# LAB_ARGS passes extra options, e.g. make lab LAB_ARGS=--no-browser
lab: $(KERNEL)
	JUPYTER_CONFIG_PATH=$(CURDIR)/.jupyter $(VENV)/bin/jupyter lab --ServerApp.root_dir=$(CURDIR) \
	  $$([ "$$(id -u)" != 0 ] || echo --allow-root) $(LAB_ARGS)

bench: $(STAMP)
	$(PY) benchmarks/run_all.py

clean:
	rm -rf book/_build .pytest_cache
