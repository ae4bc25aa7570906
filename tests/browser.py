"""A real headless Chromium over a page served on localhost: what a reader's browser does.

Used by ``test_report.py`` (issue 21.17). Chromium comes from the system packages
(``apt-get install chromium chromium-driver``, done by ``.ci/run``), driven by selenium
through ``/usr/bin/chromedriver``; nothing is downloaded at test time. Tests skip, naming
what is missing, only when the browser or the driver is absent.
"""
from __future__ import annotations

import contextlib
import functools
import http.server
import shutil
import threading
import time
from pathlib import Path

CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
CHROMEDRIVER = shutil.which("chromedriver") or "/usr/bin/chromedriver"
#: the flags of a quiet, isolated headless browser (no network beyond localhost, no first-run UI)
ARGS = ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
        "--disable-background-networking", "--disable-component-update", "--disable-sync",
        "--disable-dev-shm-usage")


def missing() -> str | None:
    """Why a browser test cannot run here, or None when it can."""
    if not Path(CHROMIUM).exists():
        return f"chromium is not installed ({CHROMIUM}): apt-get install -y chromium chromium-driver"
    if not Path(CHROMEDRIVER).exists():
        return f"chromedriver is not installed ({CHROMEDRIVER}): apt-get install -y chromium-driver"
    try:
        import selenium  # noqa: F401
    except ModuleNotFoundError:
        return "selenium is not installed: pip install -e '.[test]'"
    return None


class _Quiet(http.server.SimpleHTTPRequestHandler):
    def log_message(self, *args):  # the test output stays readable
        pass


@contextlib.contextmanager
def serve(folder):
    """``http://127.0.0.1:PORT`` serving ``folder`` from a thread, for the duration of the block."""
    handler = functools.partial(_Quiet, directory=str(folder))
    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        yield f"http://127.0.0.1:{server.server_address[1]}"
    finally:
        server.shutdown()
        server.server_close()


@contextlib.contextmanager
def chromium(profile_dir, downloads_dir=None, width=1280, height=1000):
    """A headless Chromium (selenium WebDriver) with a fresh profile; console logs kept."""
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    opts = webdriver.ChromeOptions()
    opts.binary_location = CHROMIUM
    for a in ARGS:
        opts.add_argument(a)
    opts.add_argument(f"--user-data-dir={profile_dir}")
    opts.add_argument(f"--window-size={width},{height}")
    opts.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    if downloads_dir is not None:
        opts.add_experimental_option("prefs", {"download.default_directory": str(downloads_dir),
                                               "download.prompt_for_download": False})
    driver = webdriver.Chrome(service=Service(CHROMEDRIVER), options=opts)
    try:
        if downloads_dir is not None:
            driver.execute_cdp_cmd("Browser.setDownloadBehavior", {"behavior": "allow", "downloadPath": str(downloads_dir)})
        yield driver
    finally:
        driver.quit()


def wait_loaded(driver, timeout=30.0) -> None:
    """Until the document and every image in it have finished loading (or failed)."""
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        if driver.execute_script("return document.readyState === 'complete' && "
                                 "Array.from(document.images).every(i => i.complete)"):
            return
        time.sleep(0.1)
    raise TimeoutError(f"the page did not finish loading in {timeout} s")


def console_errors(driver) -> list[str]:
    """The page's console messages at error level (uncaught exceptions, failed loads)."""
    return [e["message"] for e in driver.get_log("browser") if e.get("level") == "SEVERE"]
