"""Sphinx configuration of the HTML book.

Everything a reader sees as metadata (title, authors, table of contents,
bibliography, math macros) comes from ../myst.yml so that the Sphinx build and
the mystmd validation (scripts/validate_myst.py) can never disagree.  The
source directory is the repository root, so ``chapters/`` and ``book/`` keep
their paths; ``include_patterns`` restricts Sphinx to the files of the toc.

Run it as ``sphinx-build -W --keep-going -c book . book/_build/html`` (see the
Makefile).
"""

from __future__ import annotations

import sys
from pathlib import Path

import yaml

sys.path.insert(0, str(Path(__file__).parent / "_ext"))

import bhbook  # noqa: E402  (book/_ext/bhbook.py, needs the path above)

ROOT = Path(__file__).resolve().parent.parent
MYST = yaml.safe_load((ROOT / "myst.yml").read_text(encoding="utf-8"))["project"]

TOC_FILES = bhbook.toc_files(MYST["toc"])
DOCNAMES = [str(Path(f).with_suffix("")) for f in TOC_FILES]

# -- Project information (from myst.yml) -------------------------------------
project = MYST["title"]
author = ", ".join(a["name"] if isinstance(a, dict) else str(a) for a in MYST["authors"])
copyright = author
root_doc = DOCNAMES[0]

# -- Sources -------------------------------------------------------------------
# Only the toc's files are documents; everything else in the repository
# (.venv, node_modules, tests, benchmarks, _build, README.md, ...) is ignored.
include_patterns = TOC_FILES
exclude_patterns = ["**/.ipynb_checkpoints", "**/_build"]

extensions = [
    "myst_nb",
    "sphinx.ext.autodoc",
    "sphinx.ext.napoleon",
    "sphinx.ext.mathjax",
    "sphinxcontrib.bibtex",
]

# -- MyST ------------------------------------------------------------------------
myst_enable_extensions = bhbook.MYST_EXTENSIONS
myst_heading_anchors = 3
numfig = True  # {numref} to figures, tables and code

# -- Notebook execution (myst-nb) ----------------------------------------------
# "cache": every notebook executes once per state of the sources.  The
# jupyter-cache lives in _build/.jupyter_cache/<key>, where <key> hashes the
# library, the pinned environment and the kernel (bhbook.execution_key), and
# jupyter-cache itself matches each notebook by its code cells; so a library
# change or a code change re-executes, and nothing stale is ever rendered.
# `make test` fills that cache from the nbval run (tests/conftest.py), so its
# book step executes nothing; `make book` alone executes what is missing.
nb_execution_mode = "cache"
nb_execution_timeout = 600
nb_execution_raise_on_error = True
nb_execution_show_tb = True
nb_merge_streams = True
# Markdown that cells display (tables of results) is MyST, so pipe tables and math render.
nb_render_markdown_format = "myst"
# myst-nb would otherwise load the widget manager from a CDN on widget pages.
nb_ipywidgets_js = {}

# -- Citations -------------------------------------------------------------------
# Relative to this directory for sphinxcontrib-bibtex, to the root for mystmd.
bibtex_bibfiles = [str(ROOT / p) for p in MYST["bibliography"]]
bibtex_default_style = "plain"
bibtex_reference_style = "author_year"

# -- API reference ------------------------------------------------------------
autodoc_member_order = "bysource"
napoleon_numpy_docstring = True
napoleon_google_docstring = False
# :ivar: fields instead of attribute directives: dataclass fields documented in
# an "Attributes" section would otherwise be described twice (a -W failure).
napoleon_use_ivar = True

# -- Math: MathJax 3 from the django-static-mathjax wheel, never a CDN ----------
MATHJAX_SRC = bhbook.mathjax_es5_dir()
mathjax_path = "mathjax/tex-chtml.js"
mathjax3_config = {
    "tex": {
        "macros": bhbook.mathjax_macros(MYST.get("math", {})),
        # Without "noundefined" an unknown macro is a TeX error (mjx-merror),
        # which the browser check detects, instead of silently red text.
        "packages": {"[-]": ["noundefined"]},
    },
}

# -- HTML --------------------------------------------------------------------------
html_theme = "sphinx_book_theme"
html_title = project
html_theme_options = {
    "use_download_button": True,
    "home_page_in_toc": True,
    "show_navbar_depth": 1,
}
html_last_updated_fmt = None
html_favicon = "_static/favicon.svg"
# pydata-sphinx-theme logs a console error on a first visit without a mode.
html_context = {"default_mode": "auto"}


def setup(app):
    bhbook.setup(app, docnames=DOCNAMES, mathjax_src=MATHJAX_SRC)
