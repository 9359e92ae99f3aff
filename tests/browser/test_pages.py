"""Open every page of the built book in headless Chromium and check it.

Run after ``make book`` (``make test`` does both).  Each page must

* have all its math typeset by MathJax: no raw TeX left, no TeX error
  (``mjx-merror``, ``data-mjx-error``, "Undefined control sequence"), MathJax
  fonts loaded;
* log no console error;
* request nothing but 127.0.0.1 (and data:, blob:, about: URLs).

A screenshot of each page is saved to book/_build/screenshots/.
"""

from __future__ import annotations

import functools
import http.server
import json
import os
import shutil
import tempfile
import threading
from pathlib import Path
from urllib.parse import urlsplit

import pytest

ROOT = Path(__file__).resolve().parents[2]
HTML = ROOT / "book" / "_build" / "html"
SHOTS = ROOT / "book" / "_build" / "screenshots"
CHROMIUM = "/usr/bin/chromium"
CHROMEDRIVER = "/usr/bin/chromedriver"
REQUIRED = os.environ.get("BH_BROWSER_CHECK") == "1"

PAGES = sorted(
    p.relative_to(HTML).as_posix()
    for p in HTML.rglob("*.html")
    if not p.relative_to(HTML).parts[0].startswith(("_", "."))
) if HTML.is_dir() else []

if not PAGES:
    if REQUIRED:
        raise RuntimeError(f"no HTML pages in {HTML}: build the book first (make book)")
    pytest.skip("the book is not built (make book)", allow_module_level=True)

# Selenium must take the Debian chromedriver; if it ever tried its manager
# (which downloads drivers) this makes the attempt fail loudly instead.
os.environ["SE_MANAGER_PATH"] = "/bin/false"
os.environ.setdefault("SE_AVOID_STATS", "true")

from selenium import webdriver  # noqa: E402
from selenium.webdriver.chrome.service import Service  # noqa: E402

# Runs in the page after load; resolves with what the checks need.
PAGE_PROBE = r"""
const done = arguments[arguments.length - 1];
async function probe() {
  const result = {mathjax: !!window.MathJax, error: null};
  if (window.MathJax) {
    try { await MathJax.startup.promise; } catch (e) { result.error = String(e); }
  }
  await document.fonts.ready;
  const boxes = Array.from(document.querySelectorAll('.math'));
  result.math = boxes.length;
  result.typeset = boxes.filter(b => b.querySelector('mjx-container')).length;
  result.raw = [];
  for (const b of boxes) {
    const clone = b.cloneNode(true);
    clone.querySelectorAll('mjx-container').forEach(c => c.remove());
    const left = clone.textContent.trim();
    if (/\$|\\\(|\\\[|\\[A-Za-z]/.test(left)) result.raw.push(left.slice(0, 120));
  }
  result.errors = Array.from(
    document.querySelectorAll('mjx-merror, [data-mjx-error]')
  ).map(e => (e.getAttribute('data-mjx-error') || e.textContent).slice(0, 120));
  const text = document.body ? document.body.innerText : '';
  if (text.includes('Undefined control sequence')) result.errors.push('Undefined control sequence');
  result.fonts = Array.from(document.fonts)
    .filter(f => f.family.replace(/"/g, '').startsWith('MJX') && f.status === 'loaded')
    .map(f => f.family);
  return result;
}
probe().then(done, e => done({error: String(e)}));
"""


class _QuietHandler(http.server.SimpleHTTPRequestHandler):
    def log_message(self, *args):
        pass


@pytest.fixture(scope="module")
def server():
    handler = functools.partial(_QuietHandler, directory=str(HTML))
    httpd = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
    thread = threading.Thread(target=httpd.serve_forever, daemon=True)
    thread.start()
    yield f"http://127.0.0.1:{httpd.server_address[1]}"
    httpd.shutdown()
    httpd.server_close()


@pytest.fixture(scope="module")
def driver():
    for exe in (CHROMIUM, CHROMEDRIVER):
        if not Path(exe).is_file():
            pytest.fail(f"{exe} is missing: apt-get install chromium chromium-driver")
    profile = tempfile.mkdtemp(prefix="bh-chromium-")
    options = webdriver.ChromeOptions()
    options.binary_location = CHROMIUM
    for flag in (
        "--headless=new",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-quic",
        "--no-first-run",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
        "--disable-dev-shm-usage",
        "--window-size=1280,1400",
        f"--user-data-dir={profile}",
        # Anything not on 127.0.0.1 fails at once (and is then reported
        # below) rather than waiting for a network that is not there.
        "--host-resolver-rules=MAP * ~NOTFOUND, EXCLUDE 127.0.0.1",
    ):
        options.add_argument(flag)
    options.set_capability("goog:loggingPrefs", {"browser": "ALL", "performance": "ALL"})
    chrome = webdriver.Chrome(options=options, service=Service(executable_path=CHROMEDRIVER))
    chrome.set_script_timeout(60)
    chrome.set_page_load_timeout(60)
    # Chromium's own start page loads chrome:// resources; start from blank.
    chrome.get("about:blank")
    chrome.get_log("performance")
    yield chrome
    chrome.quit()
    shutil.rmtree(profile, ignore_errors=True)


def _requested_urls(chrome) -> list[str]:
    urls = []
    for entry in chrome.get_log("performance"):
        message = json.loads(entry["message"])["message"]
        if message["method"] == "Network.requestWillBeSent":
            urls.append(message["params"]["request"]["url"])
        elif message["method"] == "Network.webSocketCreated":
            urls.append(message["params"]["url"])
    return urls


def _is_local(url: str) -> bool:
    parts = urlsplit(url)
    if parts.scheme in ("data", "blob", "about"):
        return True
    return parts.scheme in ("http", "https", "ws") and parts.hostname == "127.0.0.1"


@pytest.mark.parametrize("page", PAGES)
def test_page(page, server, driver):
    driver.get_log("performance")  # drop what earlier pages left
    driver.get_log("browser")
    driver.get(f"{server}/{page}")
    result = driver.execute_async_script(PAGE_PROBE)

    SHOTS.mkdir(parents=True, exist_ok=True)
    driver.save_screenshot(str(SHOTS / (page.removesuffix(".html").replace("/", "__") + ".png")))

    console = [e["message"] for e in driver.get_log("browser") if e["level"] == "SEVERE"]
    outside = [u for u in _requested_urls(driver) if not _is_local(u)]

    problems = []
    if result.get("error"):
        problems.append(f"MathJax failed: {result['error']}")
    if result.get("math") and not result.get("mathjax"):
        problems.append("page has math but MathJax is not loaded")
    if result.get("typeset") != result.get("math"):
        problems.append(f"{result.get('math')} math elements, {result.get('typeset')} typeset")
    if result.get("raw"):
        problems.append(f"raw TeX left: {result['raw']}")
    if result.get("errors"):
        problems.append(f"TeX errors: {result['errors']}")
    if result.get("math") and not result.get("fonts"):
        problems.append("no MathJax font loaded")
    if console:
        problems.append(f"console errors: {console}")
    if outside:
        problems.append(f"requests leaving 127.0.0.1: {outside}")
    assert not problems, f"{page}: " + "; ".join(problems)
