"""Headless Chromium for the browser checks (test_pages.py, test_lab.py).

The test modules import the ``driver`` fixture and the helpers from here.

Debian's chromium and chromedriver, never a downloaded driver; every host but
127.0.0.1 resolves to nothing, and the tests assert from Chromium's network
log that nothing else was even requested.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from pathlib import Path
from urllib.parse import urlsplit

import pytest

ROOT = Path(__file__).resolve().parents[2]
SHOTS = ROOT / "book" / "_build" / "screenshots"
CHROMIUM = "/usr/bin/chromium"
CHROMEDRIVER = "/usr/bin/chromedriver"
# Set by the Makefile: a missing browser or book is then a failure, not a skip.
REQUIRED = os.environ.get("BH_BROWSER_CHECK") == "1"

# Selenium must take the Debian chromedriver; if it ever tried its manager
# (which downloads drivers) this makes the attempt fail loudly instead.
os.environ["SE_MANAGER_PATH"] = "/bin/false"
os.environ.setdefault("SE_AVOID_STATS", "true")


@pytest.fixture(scope="module")
def driver():
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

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
        # by the tests) rather than waiting for a network that is not there.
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


def requested_urls(chrome) -> list[str]:
    """Every URL the page requested (or opened a websocket to) since the last call."""
    urls = []
    for entry in chrome.get_log("performance"):
        message = json.loads(entry["message"])["message"]
        if message["method"] == "Network.requestWillBeSent":
            urls.append(message["params"]["request"]["url"])
        elif message["method"] == "Network.webSocketCreated":
            urls.append(message["params"]["url"])
    return urls


def is_local(url: str) -> bool:
    parts = urlsplit(url)
    if parts.scheme in ("data", "blob", "about"):
        return True
    return parts.scheme in ("http", "https", "ws") and parts.hostname == "127.0.0.1"


def save_screenshot(chrome, name: str) -> Path:
    SHOTS.mkdir(parents=True, exist_ok=True)
    path = SHOTS / f"{name}.png"
    chrome.save_screenshot(str(path))
    return path
