#!/usr/bin/env python3
"""Validate myst.yml and the book's sources with mystmd, offline.

The HTML book is built by Sphinx; this check makes sure the same sources are
also a valid mystmd (Jupyter Book 2) project, and that every cross-reference,
equation reference and citation resolves.  It works on a scratch copy whose
myst.yml gets

* ``error_rules`` that turn unresolved references and citations, and math
  KaTeX cannot render, into errors (``myst build --strict`` then fails), and
* a local stub site template, so mystmd never downloads a theme.

mystmd runs inside an empty network namespace when that is possible (root,
``unshare``), which proves it needs no network.  Exit status is mystmd's.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parent.parent
MYST = ROOT / "node_modules" / ".bin" / "myst"

ERROR_RULES = [
    "reference-target-resolves",  # {eq}, {ref}, {numref}, [](#...), and citation keys
    "reference-syntax-valid",
    "citation-is-unique",
    "citation-renders",
    "bib-file-exists",
    "identifier-is-unique",
    "math-renders",
    "toc-contents-exist",
    "link-resolves",
]
# mystmd knows nothing of myst-nb's glue (it does not execute the chapters
# here anyway): a {glue:figure} becomes a plain {figure} so that its :name:
# is still a reference target (its image: a placeholder).  Glue roles only
# draw mystmd warnings.
GLUE_FIGURE = re.compile(r"^(\s*(?:```+|:::+)\s*)\{glue:figure\}[ \t]*\S*", re.MULTILINE)
PLACEHOLDER = '<svg xmlns="http://www.w3.org/2000/svg" width="8" height="8"/>\n'
IGNORE = shutil.ignore_patterns("_build", ".ipynb_checkpoints", "__pycache__", "*.ipynb")


def main() -> int:
    if not MYST.exists():
        print(f"{MYST} is missing: run `npm ci`", file=sys.stderr)
        return 2
    config = yaml.safe_load((ROOT / "myst.yml").read_text(encoding="utf-8"))
    project = config["project"]
    project["error_rules"] = [{"id": rule, "severity": "error"} for rule in ERROR_RULES]
    config["site"] = {"template": "./_stub_site_template"}

    with tempfile.TemporaryDirectory(prefix="bh-myst-") as scratch:
        work = Path(scratch)
        for folder in ("book", "chapters"):
            if (ROOT / folder).is_dir():
                shutil.copytree(ROOT / folder, work / folder, ignore=IGNORE)
        for bib in project.get("bibliography", []):
            (work / bib).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(ROOT / bib, work / bib)
        placeholder = work / "_glue_placeholder.svg"
        placeholder.write_text(PLACEHOLDER)
        for source in work.rglob("*.md"):
            text = source.read_text(encoding="utf-8")
            if GLUE_FIGURE.search(text):
                image = os.path.relpath(placeholder, source.parent)
                text = GLUE_FIGURE.sub(lambda m: f"{m.group(1)}{{figure}} {image}", text)
                source.write_text(text, encoding="utf-8")
        template = work / "_stub_site_template"
        template.mkdir()
        (template / "template.yml").write_text("myst: v1\nkind: site\ntitle: offline stub\n")
        (work / "myst.yml").write_text(yaml.safe_dump(config, allow_unicode=True, sort_keys=False))

        command = [str(MYST), "build", "--site", "--strict", "--ci"]
        if os.geteuid() == 0 and shutil.which("unshare"):
            probe = subprocess.run(["unshare", "--net", "true"], capture_output=True)
            if probe.returncode == 0:
                command = ["unshare", "--net", *command]
        print("validate_myst:", " ".join(command), f"(in a copy at {work})", flush=True)
        try:
            result = subprocess.run(command, cwd=work, timeout=600)
        except subprocess.TimeoutExpired:
            print("validate_myst: mystmd timed out", file=sys.stderr)
            return 1
    if result.returncode:
        print("validate_myst: FAILED (see the errors above)", file=sys.stderr)
    else:
        print("validate_myst: myst.yml and all sources are valid for mystmd")
    return result.returncode


if __name__ == "__main__":
    sys.exit(main())
