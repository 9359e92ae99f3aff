"""A chapter in a real JupyterLab, rendered by jupyterlab-myst, in headless Chromium.

`make lab` opens the chapters as Jupytext notebooks (.jupyter/labconfig) and
jupyterlab-myst renders their Markdown cells as MyST.  This check starts a
JupyterLab server on 127.0.0.1 (a token, no browser, the repository's .jupyter
settings, private runtime/settings/workspace directories, a copy of the
chapter as its root), opens the chapter,
waits until every Markdown cell is rendered, and asserts from the DOM that

* no raw MyST role is left in the rendered text (``{cite:t}``, ``{eq}``, ...);
* citations, equation references, admonitions and math are MyST elements;
* every math node is typeset by KaTeX;
* nothing was requested outside 127.0.0.1.

The screenshot goes to book/_build/screenshots/jupyterlab-<chapter>.png.

jupyterlab-myst (2.x) knows neither the project's bibliography nor its math
macros: it reads macros only from a YAML block at the top of the first
Markdown cell, never myst.yml.  So a citation renders as a citation element
marked "Citation Not Found" with its key, and a formula with one of myst.yml's
macros (``\\jerk``, ...) is a KaTeX error.  Those macro errors are reported in
the test's output and tolerated, and only those: any other KaTeX error fails.
"""

from __future__ import annotations

import os
import re
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
import urllib.error
import urllib.request
import warnings
from pathlib import Path

import jupytext
import pytest
import yaml
from chromium import REQUIRED, ROOT, driver, is_local, requested_urls, save_screenshot  # noqa: F401

CHAPTER = "chapters/01-quasi-velocities.md"
SERVER_TIMEOUT = 90
RENDER_TIMEOUT = 120

# User settings of the test's own settings directory: every cell attached to
# the DOM (the default windowing renders cells as they scroll into view), and
# no autosave (opening a notebook can mark it modified).
USER_SETTINGS = {
    "@jupyterlab/notebook-extension/tracker.jupyterlab-settings": '{"windowingMode": "none"}',
    "@jupyterlab/docmanager-extension/plugin.jupyterlab-settings": '{"autosave": false}',
}

# Polled until the notebook is rendered; returns what the checks need.  The
# rendered text is read without its KaTeX output, code and flagged elements
# (counted apart), so any TeX or MyST role left in it is unrendered source.
# jupyterlab-myst marks what it could not render (an unknown citation, a
# KaTeX error) with a titled warning icon; the title is the reason.
LAB_PROBE = r"""
const panel = document.querySelector('.jp-NotebookPanel .jp-Notebook');
if (!panel) return null;
const cells = Array.from(panel.querySelectorAll('.jp-MarkdownCell'));
const views = cells.map(c => c.querySelector('.myst'))
  .filter(m => m && m.offsetParent !== null && m.textContent.trim().length > 0);
const isMarker = e => e.hasAttribute('title') && e.querySelector(':scope > svg')
  && /text-(yellow|red|orange)/.test(e.className);
const markers = views.flatMap(v => Array.from(v.querySelectorAll('[title]')).filter(isMarker));
const text = views.map(v => {
  const clone = v.cloneNode(true);
  clone.querySelectorAll('.katex, code, pre').forEach(e => e.remove());
  Array.from(clone.querySelectorAll('[title]')).filter(isMarker).forEach(e => e.remove());
  return clone.textContent;
}).join('\n');
return {
  cells: cells.length,
  rendered: views.length,
  plain: cells.filter(c => !c.querySelector('.myst') && c.querySelector('.jp-RenderedMarkdown')).length,
  roles: text.match(/\{[a-z]+(:[a-z]+)?\}`?/g) || [],
  tex: (text.match(/\$[^$\n]{0,40}|\\[A-Za-z]+/g) || []).slice(0, 10),
  katex: views.reduce((n, v) => n + v.querySelectorAll('.katex').length, 0),
  citations: views.reduce((n, v) => n + v.querySelectorAll('.cite-group, cite').length, 0),
  eqrefs: views.reduce((n, v) => n + Array.from(v.querySelectorAll('a[href^="#"]'))
    .filter(a => /^\(\d+\)$/.test(a.textContent.trim()) && !a.closest('.katex')).length, 0),
  admonitions: views.reduce((n, v) => n + v.querySelectorAll('aside.myst-admonition').length, 0),
  flagged: markers.map(e => e.getAttribute('title')),
};
"""


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _myst_macros() -> set[str]:
    project = yaml.safe_load((ROOT / "myst.yml").read_text(encoding="utf-8"))["project"]
    return {name.lstrip("\\") for name in project.get("math", {})}


@pytest.fixture(scope="module")
def lab():
    """A JupyterLab server on 127.0.0.1 serving a copy of CHAPTER; yields (url, token, log)."""
    if not (ROOT / CHAPTER).is_file():
        pytest.fail(f"{CHAPTER} is missing: point test_lab.CHAPTER at a chapter with citations and equations")
    tmp = Path(tempfile.mkdtemp(prefix="bh-lab-"))
    settings = tmp / "settings"
    for name, body in USER_SETTINGS.items():
        (settings / name).parent.mkdir(parents=True, exist_ok=True)
        (settings / name).write_text(body)
    # The server's root is a copy of the chapter: nothing the lab does can
    # touch the repository.
    root = tmp / "root"
    (root / CHAPTER).parent.mkdir(parents=True)
    shutil.copy2(ROOT / CHAPTER, root / CHAPTER)
    port, token = _free_port(), secrets.token_hex(24)
    env = dict(
        os.environ,
        # The project's lab settings (Jupytext viewer for .md, no news), and
        # no personal Jupyter configuration or runtime state.
        JUPYTER_CONFIG_PATH=str(ROOT / ".jupyter"),
        JUPYTER_CONFIG_DIR=str(tmp / "config"),
        JUPYTER_RUNTIME_DIR=str(tmp / "runtime"),
        JUPYTER_DATA_DIR=str(tmp / "data"),
    )
    command = [
        sys.executable, "-m", "jupyterlab",
        "--no-browser",
        "--ServerApp.ip=127.0.0.1",
        f"--ServerApp.port={port}",
        "--ServerApp.port_retries=0",
        f"--IdentityProvider.token={token}",
        f"--ServerApp.root_dir={root}",
        "--LabApp.news_url=None",
        "--LabApp.check_for_updates_class=jupyterlab.NeverCheckForUpdate",
        f"--LabApp.user_settings_dir={settings}",
        f"--LabApp.workspaces_dir={tmp / 'workspaces'}",
    ]
    if os.geteuid() == 0:
        command.append("--allow-root")
    log = open(tmp / "server.log", "w+")
    server = subprocess.Popen(command, env=env, stdout=log, stderr=subprocess.STDOUT)
    url = f"http://127.0.0.1:{port}"

    def server_log() -> str:
        log.flush()
        return (tmp / "server.log").read_text(errors="replace")[-4000:]

    try:
        deadline = time.monotonic() + SERVER_TIMEOUT
        while True:
            if server.poll() is not None:
                pytest.fail(f"JupyterLab exited with {server.returncode}:\n{server_log()}")
            try:
                with urllib.request.urlopen(f"{url}/api/status?token={token}", timeout=5) as r:
                    if r.status == 200:
                        break
            except (urllib.error.URLError, ConnectionError, TimeoutError):
                pass
            if time.monotonic() > deadline:
                pytest.fail(f"JupyterLab did not answer in {SERVER_TIMEOUT} s:\n{server_log()}")
            time.sleep(0.25)
        yield url, token, server_log
    finally:
        # SIGTERM: the server shuts its kernels down and exits.
        server.send_signal(signal.SIGTERM)
        try:
            server.wait(30)
        except subprocess.TimeoutExpired:
            server.kill()
            server.wait(10)
        log.close()
        shutil.rmtree(tmp, ignore_errors=True)


def test_chapter_renders_as_myst_in_jupyterlab(lab, driver):
    url, token, server_log = lab
    markdown_cells = sum(c.cell_type == "markdown" for c in jupytext.read(ROOT / CHAPTER).cells)

    driver.get_log("performance")
    driver.get_log("browser")
    driver.get(f"{url}/lab/tree/{CHAPTER}?token={token}")

    # Rendered: every Markdown cell shows its MyST output, and the number of
    # typeset formulas has stopped changing.
    deadline = time.monotonic() + RENDER_TIMEOUT
    result, previous = None, None
    while time.monotonic() < deadline:
        result = driver.execute_script(LAB_PROBE)
        if (result and result["cells"] == markdown_cells and result["rendered"] == markdown_cells
                and result == previous):
            break
        if result and result["plain"] == markdown_cells and result == previous:
            pytest.fail(f"{CHAPTER}: every Markdown cell was rendered by JupyterLab's own Markdown "
                        "renderer, not by jupyterlab-myst (is it installed and enabled? "
                        "`jupyter labextension list`)")
        previous = result
        time.sleep(1.0)
    else:
        pytest.fail(f"{CHAPTER} not rendered in {RENDER_TIMEOUT} s "
                    f"({markdown_cells} Markdown cells expected): {result}\n{server_log()}")

    name = "jupyterlab-" + Path(CHAPTER).stem
    save_screenshot(driver, name)
    console = [e["message"] for e in driver.get_log("browser") if e["level"] == "SEVERE"]
    outside = [u for u in requested_urls(driver) if not is_local(u)]

    # jupyterlab-myst has no bibliography (every citation is flagged "Citation
    # Not Found") and no myst.yml macros (their formulas are KaTeX errors);
    # anything else it flags is a failure.
    macros = _myst_macros()
    undefined = re.compile(r"Undefined control sequence: \\+([A-Za-z]+)")

    def only_macros(message: str) -> bool:
        names = set(undefined.findall(message))
        return bool(names) and names <= macros

    flagged = [f for f in result["flagged"] if f != "Citation Not Found"]
    macro_errors = [f for f in flagged if only_macros(f)]
    other_flagged = [f for f in flagged if not only_macros(f)]
    other_console = [m for m in console if not only_macros(m)]

    source = (ROOT / CHAPTER).read_text(encoding="utf-8")
    problems = []
    if result["roles"]:
        problems.append(f"raw MyST roles left: {sorted(set(result['roles']))}")
    if result["tex"]:
        problems.append(f"raw TeX left: {result['tex']}")
    if "{cite:" in source and not result["citations"]:
        problems.append("no citation element, though the chapter cites")
    if "{eq}" in source and not result["eqrefs"]:
        problems.append("no equation reference element, though the chapter has {eq} roles")
    if re.search(r"^[`:]{3,}\s*\{(note|warning|important|tip|admonition|attention|caution|danger|"
                 r"error|hint|seealso)\}", source, re.MULTILINE) and not result["admonitions"]:
        problems.append("no admonition rendered, though the chapter has one")
    if "$" in source and not result["katex"]:
        problems.append("no formula typeset by KaTeX")
    if other_flagged:
        problems.append(f"flagged by jupyterlab-myst: {other_flagged}")
    if other_console:
        problems.append(f"console errors: {other_console}")
    if outside:
        problems.append(f"requests leaving 127.0.0.1: {outside}")
    if macro_errors:
        warnings.warn(f"{CHAPTER} in JupyterLab: {len(macro_errors)} formula(s) use myst.yml macros, "
                      f"which jupyterlab-myst does not read: {macro_errors[:3]}")
    assert not problems, f"{CHAPTER} in JupyterLab: " + "; ".join(problems)
