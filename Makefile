# Entry points of the project; see README.md.  Every target creates the
# virtual environment .venv on first use (from environment.txt and pyproject.toml).

SHELL := /bin/bash
.SHELLFLAGS := -euo pipefail -c
.DEFAULT_GOAL := help

PYTHON3 ?= python3
VENV    := .venv
PY      := $(VENV)/bin/python
PIP     := $(PY) -m pip --disable-pip-version-check
STAMP   := $(VENV)/.installed
KERNEL  := $(VENV)/share/jupyter/kernels/python3/kernel.json
HTML    := book/_build/html

# pytest-xdist workers for the unit tests, the chapters and the browser check
# ("auto": one per core).  Each notebook's cells are one xdist group, so they
# run in order in one kernel; see tests/conftest.py.
JOBS    ?= auto
XDIST   := -n $(JOBS) --dist loadgroup
# The chapters: myst.yml's toc decides (scripts/notebooks.py); run in the
# recipe so that a failure of the script fails the target.
LIST_NOTEBOOKS := $(PY) scripts/notebooks.py
# 1: the book must take every notebook from the execution cache that the
# chapters' test step filled (make test); 0: it executes what is missing.
REQUIRE_CACHED ?= 0

# Tests and the build must never open a window, and notebooks must run on the
# venv's "python3" kernel even if the user has one of their own.
export MPLBACKEND := Agg
export JUPYTER_PREFER_ENV_PATH := 1
export JUPYTER_PATH := $(CURDIR)/$(VENV)/share/jupyter
export PYDEVD_DISABLE_FILE_VALIDATION := 1
# Selenium must use the Debian chromedriver, never download one.
export SE_AVOID_STATS := true
export SE_OFFLINE := true

.PHONY: help venv book test test-pytest test-unit test-chapters test-browser test-lab \
        validate-myst browser-deps node lab bench clean

help:
	@echo "make book   - build the HTML book into $(HTML) (executes the chapters not yet executed)"
	@echo "make test   - unit tests, install test and chapters (one pytest-xdist run), book build,"
	@echo "              mystmd validation, JupyterLab check, browser check"
	@echo "make lab    - open the chapters in JupyterLab"
	@echo "make bench  - run benchmarks/run_all.py"
	@echo "parts of make test: test-pytest (= test-unit + test-chapters) book validate-myst test-lab test-browser"

venv: $(STAMP) $(KERNEL)

# pip and setuptools are brought to their pins first: the current pip resolves
# this environment several times faster than the one venv bundles, and the
# pinned setuptools lets the editable install skip build isolation.  Bytecode
# is compiled afterwards on every core (pip would compile file by file), the
# library's own src/ too (every test process, kernel and the book build import
# it; where PYTHONDONTWRITEBYTECODE is set nothing else would); test suites of
# the installed packages are never imported and are left out.
# compileall's status is not checked: a few packages ship deliberately
# uncompilable .py files (templates, Python 2 fixtures), which pip ignores too.
$(STAMP): environment.txt pyproject.toml
	@# Debian's own python3 needs python3-venv for this.
	test -x $(PY) || $(PYTHON3) -m venv $(VENV) || { \
	  SUDO=$$([ "$$(id -u)" = 0 ] || echo sudo); \
	  $$SUDO apt-get update -q; \
	  DEBIAN_FRONTEND=noninteractive $$SUDO apt-get install -y -q python3-venv; \
	  $(PYTHON3) -m venv --clear $(VENV); }
	$(PIP) install -q $$(grep -E '^(pip|setuptools)==' environment.txt)
	$(PIP) install -q --no-compile -r environment.txt
	$(PIP) install -q --no-compile --no-deps --no-build-isolation -e .
	$(PY) -m compileall -qq -j 0 -x '/tests?/' $(VENV)/lib src || true
	@# Both lab extensions must be enabled and compatible with the pinned JupyterLab
	@# ("OK"; jupyterlab-myst 2.7.0, for one, wants another @jupyter/ydoc).
	$(VENV)/bin/jupyter labextension list 2>&1 | sed 's/\x1b\[[0-9;]*m//g' > $(VENV)/labextensions.txt
	grep -E 'jupyterlab-myst v[0-9.]+ enabled OK' $(VENV)/labextensions.txt >/dev/null
	grep -E 'jupyterlab-jupytext v[0-9.]+ enabled OK' $(VENV)/labextensions.txt >/dev/null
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

# myst-nb runs in "cache" mode (book/conf.py): a notebook that the chapters'
# test step has executed in this state of the sources is rendered from the
# execution cache in book/_build/.jupyter_cache, any other one is executed now.
book: $(KERNEL)
	rm -rf $(HTML) book/_build/doctrees book/_build/jupyter_execute
	BH_BOOK_REQUIRE_CACHED=$(REQUIRE_CACHED) \
	  $(VENV)/bin/sphinx-build -W --keep-going -q -b html -c book -d book/_build/doctrees . $(HTML)
	@echo "book: $(HTML)/index.html"

# Each step fails the target on its own failure, pytest's "no tests" (exit 5)
# included; nothing here is piped or masked.  Every chapter is executed once,
# under nbval; the book is then built from those executions (and fails if it
# would have to execute one again), in parallel with the mystmd validation
# and the JupyterLab check; the browser check needs the fresh book.
test: $(KERNEL) node browser-deps
	$(MAKE) --no-print-directory test-pytest
	$(MAKE) --no-print-directory -j3 --output-sync=target book validate-myst test-lab REQUIRE_CACHED=1
	$(MAKE) --no-print-directory test-browser
	@echo "make test: all steps passed"

# tests/conftest.py is loaded as a plugin: it teaches nbval to read the
# chapters' MyST Markdown and stores each passing notebook, executed, for the
# book.  Unit tests (tests/test_install.py included) and chapters share one
# xdist run, so both cores stay busy until the last test.
test-pytest: $(KERNEL)
	notebooks=$$($(LIST_NOTEBOOKS)); \
	$(PY) -m pytest -p tests.conftest --nbval-lax $(XDIST) --durations=20 $$notebooks tests/ --ignore=tests/browser

test-unit: $(STAMP)
	$(PY) -m pytest $(XDIST) tests/ --ignore=tests/browser

test-chapters: $(KERNEL)
	notebooks=$$($(LIST_NOTEBOOKS)); \
	$(PY) -m pytest -p tests.conftest --nbval-lax $(XDIST) $$notebooks

test-browser: $(STAMP) browser-deps
	BH_BROWSER_CHECK=1 $(PY) -m pytest $(XDIST) tests/browser/test_pages.py

# A real JupyterLab server (.jupyter's settings, jupyterlab-myst) in headless
# Chromium; the book need not be built.
test-lab: $(KERNEL) browser-deps
	BH_BROWSER_CHECK=1 $(PY) -m pytest tests/browser/test_lab.py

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
