"""Headless Chromium for the tests of pages: Debian's ``chromium`` driven by Playwright over the
DevTools protocol, WebGL2 drawn by SwiftShader (no GPU)."""

from __future__ import annotations

import shutil
from contextlib import contextmanager

import numpy as np
import pytest

ARGS = [
    "--no-sandbox",
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
    "--ignore-gpu-blocklist",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
]


def chromium_path():
    for name in ("chromium", "chromium-browser", "google-chrome"):
        if shutil.which(name):
            return shutil.which(name)
    return None


@contextmanager
def browser():
    """A launched Chromium, or the test skipped where there is none (``.ci/run`` installs it)."""
    sync_api = pytest.importorskip("playwright.sync_api", reason="pip install 'dichroma[test]' brings Playwright")
    path = chromium_path()
    if path is None:
        pytest.skip("no Chromium on this machine (.ci/run installs Debian's chromium)")
    with sync_api.sync_playwright() as p:
        launched = p.chromium.launch(executable_path=path, args=ARGS)
        try:
            yield launched
        finally:
            launched.close()


class Page:
    """A page opened at ``url`` with a viewport of ``size``, its console and uncaught errors recorded."""

    def __init__(self, chromium, url, size=(1150, 820)):
        self.log = []
        self.page = chromium.new_page(viewport={"width": size[0], "height": size[1]})
        self.page.on("console", lambda m: self.log.append(f"{m.type}: {m.text}"))
        self.page.on("pageerror", lambda e: self.log.append(f"uncaught: {e}"))
        self.page.goto(url)
        self.page.wait_for_selector("body[data-ready='1']", state="attached", timeout=60_000)

    def redrawn(self, before):
        """Wait until the viewer has drawn a frame after ``before`` frames."""
        import time

        deadline = time.monotonic() + 60.0  # polled from here: the page's CSP forbids wait_for_function's eval
        while self.frames() <= before:
            if time.monotonic() > deadline:
                raise TimeoutError(f"the viewer drew no frame after frame {before} within 60 s")
            self.page.wait_for_timeout(20)

    def frames(self):
        return self.page.evaluate("window.dichromaViewer.frames")

    def screenshot(self):
        """The viewport as ``(H, W, 3)`` 8-bit RGB."""
        from io import BytesIO

        from PIL import Image

        return np.asarray(Image.open(BytesIO(self.page.screenshot())).convert("RGB"))

    def close(self):
        self.page.close()
