"""The playground web app (`make demo`: Voilà serving demo/playground.ipynb) driven in headless Chromium.

Uses Debian's ``chromium`` (``.ci/run`` installs it) through playwright's Python package; playwright's
own browser downloads are never used. Skips, saying why, only where no Chromium or no playwright is
found.
"""

from __future__ import annotations

import io
import os
import re
import shutil
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

ROOT = Path(__file__).resolve().parent.parent
CHROMIUM = os.environ.get("CSGLAB_CHROMIUM") or shutil.which("chromium") or "/usr/bin/chromium"
ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
        "--disable-component-update", "--disable-sync", "--no-first-run"]
PAGE_TIMEOUT_MS = 300_000


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait_http(url: str, proc: subprocess.Popen, timeout: float = 120.0) -> None:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if proc.poll() is not None:
            raise AssertionError(f"voila exited with status {proc.returncode} before serving {url}")
        try:
            with urllib.request.urlopen(url + "voila/static/", timeout=5):
                return
        except urllib.error.HTTPError:
            return  # the server answers (a 404 for the folder is fine)
        except OSError:
            time.sleep(0.5)
    raise AssertionError(f"voila did not answer on {url} within {timeout:.0f} s")


@pytest.fixture
def voila_url(tmp_path):
    """Voilà serving the demo notebook on a free port; exports go to ``tmp_path``."""
    voila = Path(sys.executable).parent / "voila"
    if not voila.exists():
        pytest.skip("voila is not installed in this environment (pip install -e '.[dev]')")
    port = _free_port()
    env = {**os.environ, "CSGLAB_EXPORT_DIR": str(tmp_path / "exports"), "PYTHONUNBUFFERED": "1"}
    log = open(tmp_path / "voila.log", "w")
    proc = subprocess.Popen([str(voila), str(ROOT / "demo" / "playground.ipynb"), "--no-browser",
                             f"--port={port}", "--Voila.ip=127.0.0.1", "--Voila.port_retries=0"],
                            cwd=ROOT / "demo", env=env, stdout=log, stderr=subprocess.STDOUT)
    url = f"http://127.0.0.1:{port}/"
    try:
        _wait_http(url, proc)
        yield url
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        log.close()


def _png(data: bytes) -> np.ndarray:
    return np.asarray(Image.open(io.BytesIO(data)).convert("RGB"), dtype=np.float64)


def _face_labels(img: np.ndarray) -> np.ndarray:
    """The right fifth of the result panels: the face-label image."""
    return img[:, 4 * img.shape[1] // 5:]


def test_playground_in_chromium(voila_url, tmp_path):
    if not Path(CHROMIUM).exists():
        pytest.skip(f"no Chromium at {CHROMIUM} (apt-get install chromium; .ci/run installs it)")
    sync_api = pytest.importorskip("playwright.sync_api", reason="playwright is not installed "
                                   "(pip install -e '.[dev]')")
    errors: list[str] = []
    with sync_api.sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, args=ARGS, headless=True)
        try:
            page = browser.new_page(viewport={"width": 1400, "height": 1100})
            # Voilà's lab template links Font Awesome from a CDN; there is no network here (nor, often, in
            # a classroom): answer outside requests with an empty stylesheet and list them.
            outside: list[str] = []

            def offline(route) -> None:
                outside.append(route.request.url)
                route.fulfill(status=200, content_type="text/css", body="")

            page.route(re.compile(r"^https?://(?!127\.0\.0\.1[:/])"), offline)
            page.on("pageerror", lambda e: errors.append(f"page error: {e}"))
            page.on("console", lambda m: errors.append(f"console {m.type}: {m.text}") if m.type == "error"
                    else None)
            page.goto(voila_url, timeout=PAGE_TIMEOUT_MS)
            status = page.locator(".csglab-status")

            def wait_status(text: str) -> None:
                page.wait_for_function("t => (document.querySelector('.csglab-status') || {}).innerText"
                                       "?.includes(t)", arg=text, timeout=PAGE_TIMEOUT_MS)

            wait_status("done:")
            assert "(12, 4)" in status.inner_text()
            result = page.locator("img.csglab-result")
            before = _png(result.screenshot())
            readout = page.locator(".csglab-k-neg .widget-readout")
            readout.click()
            page.keyboard.press("Control+A")
            page.keyboard.type("2")
            page.keyboard.press("Enter")
            wait_status("new setting")
            assert "(12, 2)" in status.inner_text()
            page.locator("button.csglab-fit").click()
            page.wait_for_function("() => { const s = document.querySelector('.csglab-status'); return s && "
                                   "s.innerText.includes('done:') && s.innerText.includes('(12, 2)'); }",
                                   timeout=PAGE_TIMEOUT_MS)
            page.wait_for_timeout(500)  # let the last widget messages land
            after = _png(result.screenshot())
            shot = tmp_path / "playground.png"
            page.screenshot(path=str(shot), full_page=True)
        finally:
            browser.close()
    assert not errors, errors
    assert all("fontawesome" in u for u in outside), outside  # nothing else leaves the machine
    assert before.shape == after.shape and before.shape[1] > 500, before.shape
    change = np.abs(_face_labels(after) - _face_labels(before)).mean()
    assert change > 5.0, f"the face-label figure did not change (mean |Δ| = {change:.2f} of 255)"
    saved = Image.open(shot)
    assert saved.size[0] >= 1000 and saved.size[1] >= 600, saved.size
