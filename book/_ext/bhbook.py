"""Sphinx glue that lets ../../myst.yml drive the book (used by book/conf.py).

It also owns the *execution cache* that lets the chapters run only once in
``make test``: tests/conftest.py runs each notebook under nbval and stores the
executed notebook in a jupyter-cache, and the book build (myst-nb in "cache"
mode) takes the outputs from there.  A stored execution is used only if it is
current:

* jupyter-cache matches a notebook by the hash of its code cells (sources and
  metadata) and kernelspec, so any change to a chapter's code misses;
* the cache directory itself is named after :func:`execution_key`, a hash of
  everything else the outputs depend on (the library's sources, the pinned
  environment, the kernel, Python), so a library change starts a new, empty
  cache and the book executes the chapters itself.

Markdown-only edits keep their cached outputs, which is right: the outputs
come from the code alone.
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import importlib
import os
import pkgutil
import re
import shutil
import sys
from pathlib import Path

# The API page lists these modules in this order when they exist; public
# modules added to bhutils later are appended alphabetically.
API_MODULES = [
    "basis",
    "system",
    "mechanics",
    "optimal",
    "classical",
    "bvp",
    "shooting",
    "native",
    "direct",
    "plotting",
]
API_DOCNAME = "book/api"

ROOT = Path(__file__).resolve().parents[2]

# The MyST syntax of the chapters; conf.py sets myst_enable_extensions from it
# and the test step reads the notebooks with it, so both see the same cells.
MYST_EXTENSIONS = ["dollarmath", "amsmath", "colon_fence", "deflist"]

# What a chapter's outputs depend on besides its own code cells (paths
# relative to the repository root; directories are read recursively).  The
# chapters' directory is included for any data file a chapter might read;
# its Markdown files are the notebooks themselves and are left out.
EXECUTION_INPUTS = ["src", "environment.txt", "pyproject.toml", "chapters"]
CACHE_DIRNAME = ".jupyter_cache"
# Set by `make test` for the book step: every notebook must then come from
# the cache filled by the test step (no second execution).
REQUIRE_CACHED_ENV = "BH_BOOK_REQUIRE_CACHED"


def _input_files(root: Path):
    for name in EXECUTION_INPUTS:
        path = root / name
        if path.is_file():
            yield path
        elif path.is_dir():
            for f in sorted(path.rglob("*")):
                if not f.is_file() or "__pycache__" in f.parts or f.suffix == ".pyc":
                    continue
                if name == "chapters" and f.suffix in (".md", ".ipynb"):
                    continue
                if ".ipynb_checkpoints" in f.parts:
                    continue
                yield f


def execution_key(root: Path = ROOT, kernel_name: str = "python3") -> str:
    """Hash of what the chapters' outputs depend on besides their code cells."""
    from jupyter_client.kernelspec import KernelSpecManager, NoSuchKernel

    h = hashlib.sha256()
    h.update(sys.version.encode())
    try:
        spec = KernelSpecManager().get_kernel_spec(kernel_name)
        h.update(repr((spec.argv, sorted(spec.env.items()))).encode())
    except NoSuchKernel:
        h.update(b"no kernel " + kernel_name.encode())
    for f in _input_files(root):
        h.update(f.relative_to(root).as_posix().encode() + b"\0")
        h.update(hashlib.sha256(f.read_bytes()).digest())
    return h.hexdigest()[:16]


def execution_cache_path(build_dir: Path, root: Path = ROOT) -> Path:
    """The jupyter-cache of this state of the sources, under ``build_dir``.

    Caches of other states are removed: they can never match again.
    """
    base = Path(build_dir) / CACHE_DIRNAME
    path = base / execution_key(root)
    if base.is_dir():
        for old in base.iterdir():
            if old.name in (path.name, f"{path.name}.lock"):
                continue
            if old.is_dir():
                shutil.rmtree(old, ignore_errors=True)
            elif old.suffix == ".lock":
                old.unlink(missing_ok=True)
    return path


@contextlib.contextmanager
def locked_cache(path: Path):
    """The jupyter-cache at ``path``, opened under an exclusive file lock.

    The test step's xdist workers store notebooks concurrently; the lock keeps
    their writes to the cache's SQLite database and folders apart.
    """
    from jupyter_cache import get_cache

    path.mkdir(parents=True, exist_ok=True)
    with open(path.parent / f"{path.name}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        try:
            yield get_cache(str(path))
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)


def read_notebook(path: Path):
    """A MyST Markdown notebook read exactly as the book build reads it.

    myst-nb's own reader is used (not jupytext's), so the cells that the test
    step executes, and the cache key computed from them, are the book's.
    """
    from myst_nb.core.read import read_myst_markdown_notebook
    from myst_parser.config.main import MdParserConfig

    config = MdParserConfig(enable_extensions=set(MYST_EXTENSIONS))
    return read_myst_markdown_notebook(
        Path(path).read_text(encoding="utf-8"), config=config, add_source_map=True, path=str(path)
    )


def is_text_notebook(path: Path) -> bool:
    """True for a MyST Markdown notebook (front matter with a kernelspec)."""
    from myst_nb.core.read import is_myst_markdown_notebook

    path = Path(path)
    if path.suffix != ".md" or not path.is_file():
        return False
    return is_myst_markdown_notebook(path.read_text(encoding="utf-8"))


def notebooks(root: Path = ROOT) -> list[str]:
    """The notebooks of the book: the toc's, plus any other in chapters/."""
    import yaml

    project = yaml.safe_load((root / "myst.yml").read_text(encoding="utf-8"))["project"]
    found = [f for f in toc_files(project["toc"]) if is_text_notebook(root / f)]
    for f in sorted((root / "chapters").glob("*.md")):
        rel = f.relative_to(root).as_posix()
        if rel not in found and is_text_notebook(f):
            found.append(rel)
    return found


def toc_files(toc: list) -> list[str]:
    """Flatten a mystmd toc (entries with ``file`` and/or ``children``)."""
    files = []
    for entry in toc:
        if "file" in entry:
            files.append(entry["file"])
        files.extend(toc_files(entry.get("children", [])))
    return files


def mathjax_macros(math: dict) -> dict:
    """mystmd ``project.math`` -> MathJax 3 ``tex.macros``."""
    macros = {}
    for name, value in math.items():
        body = value["macro"] if isinstance(value, dict) else value
        nargs = max((int(n) for n in re.findall(r"#(\d)", body)), default=0)
        macros[name.lstrip("\\")] = [body, nargs] if nargs else body
    return macros


def mathjax_es5_dir() -> Path:
    import mathjax  # the django-static-mathjax wheel

    es5 = Path(mathjax.__file__).parent / "static" / "mathjax" / "es5"
    if not (es5 / "tex-chtml.js").is_file():
        raise RuntimeError(f"MathJax 3 not found at {es5}")
    return es5


def _copy_mathjax(app, src: Path) -> None:
    # All of es5 is copied, not just tex-chtml.js: MathJax loads its fonts and
    # autoloaded TeX extensions (e.g. boldsymbol) relative to that file.
    if app.builder.format != "html":
        return
    dest = Path(app.outdir) / "_static" / "mathjax"
    if not (dest / "tex-chtml.js").is_file():
        shutil.copytree(src, dest, dirs_exist_ok=True)


def _toctree_markdown(docnames: list[str]) -> str:
    entries = "\n".join("/" + name for name in docnames[1:])
    return f"\n\n```{{toctree}}\n:hidden:\n:maxdepth: 2\n\n{entries}\n```\n"


def _api_markdown() -> str:
    try:
        package = importlib.import_module("bhutils")
    except ModuleNotFoundError as err:
        if err.name != "bhutils":
            raise
        return "\n\nThe `bhutils` package is not installed in this environment.\n"
    found = {
        m.name
        for m in pkgutil.iter_modules(package.__path__)
        if not m.name.startswith("_")
    }
    names = [n for n in API_MODULES if n in found] + sorted(found - set(API_MODULES))
    parts = []
    if package.__doc__:
        parts.append("```{eval-rst}\n.. automodule:: bhutils\n```\n")
    for name in names:
        # :ignore-module-all: documents only what a module defines itself, so
        # names re-exported elsewhere are never described twice.
        parts.append(
            f"## `bhutils.{name}`\n\n"
            "```{eval-rst}\n"
            f".. automodule:: bhutils.{name}\n"
            "   :members:\n"
            "   :ignore-module-all:\n"
            "   :show-inheritance:\n"
            "```\n"
        )
    if not parts:
        parts.append("The `bhutils` package has no documented modules yet.\n")
    return "\n\n" + "\n".join(parts)


def _inject(app, docname: str, source: list[str], *, docnames: list[str]) -> None:
    if docname == docnames[0]:
        source[0] += _toctree_markdown(docnames)
    if docname == API_DOCNAME:
        source[0] += _api_markdown()


def _offer_notebook(app, pagename, templatename, context, doctree) -> None:
    # sphinx-book-theme only offers the executed .ipynb of a text notebook when
    # launch buttons are configured; do its copy here (priority < 501, before
    # its header buttons are built) without any launch service.
    executed = Path(app.outdir).parent / "jupyter_execute" / f"{pagename}.ipynb"
    if not executed.is_file():
        return
    target = Path(app.outdir) / "_sources" / f"{pagename}.ipynb"
    target.parent.mkdir(parents=True, exist_ok=True)
    shutil.copy2(executed, target)
    context["ipynb_source"] = f"{pagename}.ipynb"


def _root_redirect(app, exception) -> None:
    # The root document is book/index; give the site an index.html too.
    if exception or app.builder.format != "html" or app.config.root_doc == "index":
        return
    target = app.builder.get_target_uri(app.config.root_doc)
    (Path(app.outdir) / "index.html").write_text(
        "<!DOCTYPE html>\n<html><head><meta charset=\"utf-8\">"
        f"<title>{app.config.project}</title>"
        '<link rel="icon" href="data:,">'
        f"<meta http-equiv=\"refresh\" content=\"0; url={target}\"></head>"
        f"<body><p><a href=\"{target}\">{app.config.project}</a></p></body></html>\n",
        encoding="utf-8",
    )


def _set_cache_path(app, config) -> None:
    # Next to the output directory, as myst-nb's default is, so that a build
    # into another directory (benchmarks/book_build_time.py) starts empty.
    config.nb_execution_cache_path = str(execution_cache_path(Path(app.outdir).parent))


def _require_cached(app, docname: str, source: list[str]) -> None:
    # In `make test` the test step has executed every notebook; one that is
    # not in the cache would be executed a second time here.
    from jupyter_cache import get_cache
    from myst_nb.core.read import create_nb_reader
    from sphinx.errors import ExtensionError

    path = app.env.doc2path(docname)
    reader = create_nb_reader(str(path), app.env.myst_config, app.env.mystnb_config, source[0])
    if reader is None:
        return
    cache = app.env.mystnb_config.execution_cache_path
    try:
        get_cache(cache).match_cache_notebook(reader.read(source[0]))
    except KeyError:
        raise ExtensionError(
            f"{docname}: no executed copy of this notebook in {cache}, though the "
            f"test step should have stored one ({REQUIRE_CACHED_ENV}=1). Run the "
            "chapters under nbval first (make test-chapters), or build without "
            f"{REQUIRE_CACHED_ENV} (make book) to execute them here."
        ) from None


def setup(app, *, docnames: list[str], mathjax_src: Path) -> None:
    app.connect("config-inited", _set_cache_path)
    if os.environ.get(REQUIRE_CACHED_ENV) == "1":
        app.connect("source-read", _require_cached)
    app.connect("builder-inited", lambda app: _copy_mathjax(app, mathjax_src))
    app.connect(
        "source-read",
        lambda app, docname, source: _inject(app, docname, source, docnames=docnames),
    )
    app.connect("html-page-context", _offer_notebook, priority=500)
    app.connect("build-finished", _root_redirect)
