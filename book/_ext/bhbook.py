"""Sphinx glue that lets ../../myst.yml drive the book (used by book/conf.py)."""

from __future__ import annotations

import importlib
import pkgutil
import re
import shutil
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


def setup(app, *, docnames: list[str], mathjax_src: Path) -> None:
    app.connect("builder-inited", lambda app: _copy_mathjax(app, mathjax_src))
    app.connect(
        "source-read",
        lambda app, docname, source: _inject(app, docname, source, docnames=docnames),
    )
    app.connect("html-page-context", _offer_notebook, priority=500)
    app.connect("build-finished", _root_redirect)
