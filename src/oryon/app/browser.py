"""Headless Chromium (Debian's `chromium` + `chromium-driver`, driven by selenium) for the browser tests
and the README screenshots, and a demo server running in a background thread.

Nothing is downloaded: the browser and its driver are the system's, selenium's own driver manager is
never asked (the driver path is given), and Chromium starts with a fresh profile and its background
networking off.
"""
from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
import threading

from oryon.errors import OryonInputError

CHROMIUM_FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                  "--disable-background-networking", "--disable-component-update", "--disable-sync",
                  "--disable-dev-shm-usage", "--hide-scrollbars")


def find_chromium() -> tuple[str, str] | None:
    """(browser, driver) paths of the system's Chromium, or None when either is missing."""
    browser = shutil.which("chromium") or shutil.which("chromium-browser")
    driver = shutil.which("chromedriver")
    return (browser, driver) if browser and driver else None


@contextlib.contextmanager
def headless_chromium(width: int = 1400, height: int = 1000):
    """A selenium WebDriver on headless Chromium with a throw-away profile; quit on exit."""
    found = find_chromium()
    if found is None:
        raise OryonInputError("Chromium not found: install Debian's chromium and chromium-driver (scripts/setup.sh)")
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    os.environ.setdefault("SE_OFFLINE", "true")  # selenium must not look for drivers online
    profile = tempfile.mkdtemp(prefix="oryon-chromium-")
    options = webdriver.ChromeOptions()
    options.binary_location = found[0]
    for flag in CHROMIUM_FLAGS:
        options.add_argument(flag)
    options.add_argument(f"--user-data-dir={profile}")
    options.add_argument(f"--window-size={width},{height}")
    driver = webdriver.Chrome(options=options, service=Service(executable_path=found[1]))
    try:
        yield driver
    finally:
        driver.quit()
        shutil.rmtree(profile, ignore_errors=True)


@contextlib.contextmanager
def running_demo_server(service=None):
    """The demo server on 127.0.0.1 at a free port, serving from a thread; yields its base URL."""
    from oryon.app.server import make_server

    server = make_server("127.0.0.1", 0, service, quiet=True)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        yield f"http://127.0.0.1:{server.server_address[1]}"
    finally:
        server.shutdown()
        server.server_close()
        thread.join(timeout=10)
