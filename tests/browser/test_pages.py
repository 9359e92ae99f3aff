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
import re
import threading

import pytest
from selenium.common.exceptions import TimeoutException
from selenium.webdriver.support.ui import WebDriverWait
from chromium import REQUIRED, ROOT, driver, is_local, requested_urls, save_screenshot  # noqa: F401

HTML = ROOT / "book" / "_build" / "html"

PAGES = sorted(
    p.relative_to(HTML).as_posix()
    for p in HTML.rglob("*.html")
    if not p.relative_to(HTML).parts[0].startswith(("_", "."))
) if HTML.is_dir() else []

if not PAGES:
    if REQUIRED:
        raise RuntimeError(f"no HTML pages in {HTML}: build the book first (make book)")
    pytest.skip("the book is not built (make book)", allow_module_level=True)

# Runs in the page after load; resolves with what the checks need.
PAGE_PROBE = r"""
const done = arguments[arguments.length - 1];
async function probe() {
  const result = {mathjax: !!window.MathJax, error: null};
  if (window.MathJax) {
    // window.MathJax is first the page's configuration object; MathJax.startup appears only
    // once the (deferred) MathJax script has run, so wait for it (at most 20 s) before awaiting.
    const t0 = Date.now();
    while (!(MathJax.startup && MathJax.startup.promise) && Date.now() - t0 < 20000) {
      await new Promise(r => setTimeout(r, 50));
    }
    if (!(MathJax.startup && MathJax.startup.promise)) {
      result.error = 'MathJax did not start within 20 s';
    } else {
      try { await MathJax.startup.promise; } catch (e) { result.error = String(e); }
    }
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


#: ``<meta http-equiv="refresh" content="0; url=...">`` of a page that only redirects (the root index.html).
REFRESH = re.compile(r'<meta http-equiv="refresh" content="\d+;\s*url=([^"]+)"', re.IGNORECASE)


def _follow_redirect(driver, page: str, seconds: float = 20.0) -> None:
    """If ``page`` redirects by a meta refresh, wait until the browser has landed on its target.

    The probe would otherwise start on the redirecting page and finish on its target, half loaded
    (once: "page has math but MathJax is not loaded" for index.html, whose target has math).
    """
    m = REFRESH.search((HTML / page).read_text(encoding="utf-8"))
    if m is None:
        return
    target = (HTML / page).parent.joinpath(m.group(1)).resolve().relative_to(HTML.resolve()).as_posix()
    assert (HTML / target).is_file(), f"{page} redirects to {target}, which the build does not have"
    try:
        WebDriverWait(driver, seconds, poll_frequency=0.05).until(
            lambda d: d.current_url.endswith("/" + target)
            and d.execute_script("return document.readyState") == "complete")
    except TimeoutException:
        pytest.fail(f"{page} did not redirect to {target} within {seconds:g} s (at {driver.current_url})")


@pytest.mark.parametrize("page", PAGES)
def test_page(page, server, driver):
    driver.get_log("performance")  # drop what earlier pages left
    driver.get_log("browser")
    driver.get(f"{server}/{page}")
    _follow_redirect(driver, page)
    result = driver.execute_async_script(PAGE_PROBE)

    save_screenshot(driver, page.removesuffix(".html").replace("/", "__"))

    console = [e["message"] for e in driver.get_log("browser") if e["level"] == "SEVERE"]
    outside = [u for u in requested_urls(driver) if not is_local(u)]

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
