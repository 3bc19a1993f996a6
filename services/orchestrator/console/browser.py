"""The console and a real browser, started the way its tests, benchmark and screenshots need them:
``hitl console`` as its own process on a free port, and Debian's Chromium driven by Playwright
(launched by its path: Playwright's own browser download is never used)."""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
import threading
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

REPO = Path(__file__).resolve().parents[3]
#: Headless, no sandbox (root in CI), and none of the background connections that a closed
#: network refuses at every start.
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync"]


def chromium_path() -> str:
    """Debian's Chromium (``$HITL_CHROMIUM`` overrides); FileNotFoundError says how to install it."""
    path = os.environ.get("HITL_CHROMIUM") or shutil.which("chromium") or shutil.which("chromium-browser")
    if path is None:
        raise FileNotFoundError("Chromium is not installed: `bash deploy/install-system-deps.sh` installs it "
                                "(apt-get install chromium)")
    return path


@contextmanager
def console_process(endpoint: str, log_path: Path, robot: str = "demo", port: int = 0) -> Iterator[str]:
    """``hitl console`` connected to ``endpoint`` on ``port`` (0: a free one); yields the address it
    printed (token included); RuntimeError when it did not start (the port taken). Its later output
    goes to ``log_path``."""
    proc = subprocess.Popen([sys.executable, "-m", "services.orchestrator.cli", "console", "-e", endpoint,
                             "--port", str(port), "--robot", robot], cwd=REPO, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, env=os.environ | {"PYTHONPATH": str(REPO)})
    try:
        line = proc.stdout.readline()
        if not line.startswith("console: open http://"):
            raise RuntimeError(f"hitl console printed {line!r}{proc.stdout.read()}")
        log = open(log_path, "w")
        # Drained on a thread: a full pipe would stall the console.
        threading.Thread(target=lambda: [log.write(text) or log.flush() for text in proc.stdout], daemon=True).start()
        yield line.split("open ", 1)[1].strip()
    finally:
        proc.terminate()
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()


@contextmanager
def chromium() -> Iterator:
    """A Playwright Chromium browser (headless)."""
    from playwright.sync_api import sync_playwright

    with sync_playwright() as playwright:
        browser = playwright.chromium.launch(executable_path=chromium_path(), headless=True, args=CHROMIUM_ARGS)
        try:
            yield browser
        finally:
            browser.close()
