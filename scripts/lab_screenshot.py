"""Drive JupyterLab in headless Chromium: open-then-save leaves the notebooks unchanged, and a
screenshot of 03_dqn_vs_ddqn training at the ``quick`` budget with its progress bar.

    python scripts/lab_screenshot.py --save-check             # every notebook: open, Ctrl+S, compare bytes
    python scripts/lab_screenshot.py --screenshot docs/lab_progress.png [--wait 60]

Needs ``chromium`` on the PATH (Debian: ``apt-get install chromium``). Everything runs on a copy
of ``notebooks/`` in a scratch folder (results and runs go there too), with the project kernel
installed in a scratch Jupyter data folder as ``make kernel`` installs it into the venv
(``scripts/lab_server.py``). Chromium
is driven over its DevTools protocol (``--remote-debugging-port``) with websocket-client,
which JupyterLab installs; the notebook is run with the keyboard (Shift+Enter), as a user does.
For the screenshot the copy's parameters cell says ``budget = "quick"``; the run is stopped once
the picture is taken.
"""

from __future__ import annotations

import argparse
import base64
import json
import shutil
import subprocess
import sys
import tempfile
import time
import urllib.request
from pathlib import Path

import websocket

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "scripts"))
from lab_server import JupyterServer, free_port  # noqa: E402


def _wait_http(url: str, seconds: float = 60) -> bytes:
    deadline = time.time() + seconds
    while True:
        try:
            with urllib.request.urlopen(url, timeout=5) as r:
                return r.read()
        except OSError:
            if time.time() > deadline:
                raise
            time.sleep(0.5)


class Browser:
    """A headless Chromium page driven over the DevTools protocol."""

    def __init__(self, scratch: Path, width: int = 1280, height: int = 860):
        self.port = free_port()
        self.process = subprocess.Popen(
            ["chromium", "--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
             f"--remote-debugging-port={self.port}", f"--user-data-dir={scratch / 'chromium'}",
             f"--window-size={width},{height}", "--hide-scrollbars", "about:blank"],
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        _wait_http(f"http://127.0.0.1:{self.port}/json/version")
        pages = json.loads(_wait_http(f"http://127.0.0.1:{self.port}/json/list"))
        page = next(p for p in pages if p["type"] == "page")
        self.ws = websocket.create_connection(page["webSocketDebuggerUrl"], timeout=60, suppress_origin=True)
        self.next_id = 0
        self.call("Page.enable")
        self.call("Emulation.setDeviceMetricsOverride", width=width, height=height, deviceScaleFactor=1, mobile=False)

    def call(self, method: str, **params):
        self.next_id += 1
        self.ws.send(json.dumps({"id": self.next_id, "method": method, "params": params}))
        while True:
            message = json.loads(self.ws.recv())
            if message.get("id") == self.next_id:
                if "error" in message:
                    raise RuntimeError(f"{method}: {message['error']}")
                return message.get("result", {})

    def js(self, expression: str):
        result = self.call("Runtime.evaluate", expression=expression, returnByValue=True, awaitPromise=True)
        return result.get("result", {}).get("value")

    def wait_for(self, expression: str, seconds: float = 90) -> None:
        deadline = time.time() + seconds
        while not self.js(expression):
            if time.time() > deadline:
                raise TimeoutError(f"page never satisfied: {expression}")
            time.sleep(0.5)

    def click(self, selector: str) -> None:
        box = self.js(f"(() => {{ const r = document.querySelector({json.dumps(selector)}).getBoundingClientRect();"
                      f" return [r.x + Math.min(40, r.width / 2), r.y + Math.min(12, r.height / 2)]; }})()")
        for kind in ("mousePressed", "mouseReleased"):
            self.call("Input.dispatchMouseEvent", type=kind, x=box[0], y=box[1], button="left", clickCount=1)

    def key(self, key: str, code: str, key_code: int, modifiers: int = 0) -> None:
        """modifiers: 1 Alt, 2 Ctrl, 4 Meta, 8 Shift (DevTools' bit field)."""
        for kind in ("rawKeyDown", "keyUp"):
            self.call("Input.dispatchKeyEvent", type=kind, key=key, code=code, windowsVirtualKeyCode=key_code,
                      nativeVirtualKeyCode=key_code, modifiers=modifiers)

    def screenshot(self, path: Path) -> None:
        data = self.call("Page.captureScreenshot", format="png")["data"]
        path.write_bytes(base64.b64decode(data))

    def close(self) -> None:
        self.ws.close()
        self.process.terminate()
        self.process.wait(timeout=30)


def start_lab(root: Path, scratch: Path) -> JupyterServer:
    """JupyterLab serving ``root``, without its news and update checks, one BLAS thread a kernel."""
    return JupyterServer(root, scratch, app="jupyterlab",
                         args=["--LabApp.news_url=", "--LabApp.check_for_updates_class=jupyterlab.NeverCheckForUpdate"],
                         env={"OMP_NUM_THREADS": "1", "ETNAPATROL_PROGRESS": None})


def lab_url(lab: JupyterServer, path: str) -> str:
    return f"{lab.base}/lab/tree/{path}?token={lab.token}&reset"


#: The first cell of the notebook on screen (JupyterLab hides the panels of other tabs).
CELL = ".jp-NotebookPanel:not(.lm-mod-hidden) .jp-Notebook .jp-Cell"


def open_notebook(browser: Browser, lab: JupyterServer, path: str) -> None:
    browser.call("Page.navigate", url=lab_url(lab, path))
    browser.wait_for("document.querySelectorAll('.jp-Notebook .jp-Cell').length > 2")
    # the kernel is up (JupyterLab has then written kernelspec and language_info into the model)
    browser.wait_for("[...document.querySelectorAll('.jp-Notebook-ExecutionIndicator')]"
                     ".some(e => (e.getAttribute('data-status') || '') === 'idle')", seconds=120)


def save_check(scratch: Path) -> int:
    root = scratch / "root"
    shutil.copytree(ROOT / "notebooks", root / "notebooks")
    lab, browser = start_lab(root, scratch), Browser(scratch)
    failed = 0
    try:
        for nb in sorted((ROOT / "notebooks").glob("*.ipynb")):
            open_notebook(browser, lab, f"notebooks/{nb.name}")
            copy = root / "notebooks" / nb.name
            before = copy.stat().st_mtime_ns
            browser.click(CELL)
            browser.key("s", "KeyS", 83, modifiers=2)  # Ctrl+S
            deadline = time.time() + 30
            while copy.stat().st_mtime_ns == before and time.time() < deadline:
                time.sleep(0.2)
            saved = copy.stat().st_mtime_ns != before
            same = copy.read_bytes() == nb.read_bytes()
            failed += not (saved and same)
            print(f"{nb.name}: {'saved' if saved else 'NOT SAVED'} by JupyterLab, "
                  f"{'identical to the committed file' if same else 'DIFFERS from the committed file'}", flush=True)
            if not same:
                import difflib

                sys.stdout.writelines(list(difflib.unified_diff(nb.read_text().splitlines(True),
                                                                copy.read_text().splitlines(True)))[:40])
    finally:
        browser.close()
        lab.close()
    return 1 if failed else 0


def screenshot(scratch: Path, out: Path, wait: float) -> int:
    import nbformat

    root = scratch / "root"
    shutil.copytree(ROOT / "notebooks", root / "notebooks")
    path = root / "notebooks" / "03_dqn_vs_ddqn.ipynb"
    nb = nbformat.read(path, as_version=4)
    params = next(c for c in nb.cells if "parameters" in c.metadata.get("tags", []))
    params.source = params.source.replace('budget = "smoke"', 'budget = "quick"')
    nbformat.write(nb, path)
    lab, browser = start_lab(root, scratch), Browser(scratch)
    try:
        open_notebook(browser, lab, "notebooks/03_dqn_vs_ddqn.ipynb")
        browser.click(CELL)
        browser.key("Escape", "Escape", 27)
        for _ in range(4):  # the title, the parameters, setup, then the training cell
            browser.key("Enter", "Enter", 13, modifiers=8)
            time.sleep(1.0)
        # the plan's bar with the current run's episode, kappa and steps/s
        browser.wait_for("[...document.querySelectorAll('.jp-OutputArea-output')]"
                         ".some(e => e.textContent.includes('kappa='))", seconds=wait + 120)
        time.sleep(wait)
        browser.js("(() => { const el = [...document.querySelectorAll('.jp-OutputArea-output')]"
                   ".find(e => e.textContent.includes('kappa=')); el.scrollIntoView({block: 'center'}); })()")
        # decline JupyterLab's "notified about official Jupyter news?" toast, which covers the page
        browser.js("[...document.querySelectorAll('.Toastify button, .jp-toast-button')]"
                   ".filter(b => b.textContent.trim() === 'No').forEach(b => b.click())")
        time.sleep(1.5)
        raw = scratch / "raw.png"
        browser.screenshot(raw)
        text = browser.js("[...document.querySelectorAll('.jp-OutputArea-output')].map(e => e.textContent)"
                          ".filter(t => t.includes('kappa=')).join(' | ')")
        print(f"bar text: {text}")
    finally:
        browser.close()
        lab.close()
    from PIL import Image

    image = Image.open(raw).convert("RGB").quantize(colors=128)
    out.parent.mkdir(parents=True, exist_ok=True)
    image.save(out, optimize=True)
    print(f"{out}: {out.stat().st_size / 1024:.0f} KB")
    return 0


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--save-check", action="store_true")
    parser.add_argument("--screenshot", type=Path)
    parser.add_argument("--wait", type=float, default=20, help="seconds of training shown before the picture")
    args = parser.parse_args(argv)
    if shutil.which("chromium") is None:
        raise SystemExit("chromium is not on the PATH (Debian: apt-get install chromium)")
    rc = 0
    with tempfile.TemporaryDirectory(prefix="etnapatrol-lab-") as tmp:
        if args.save_check:
            rc |= save_check(Path(tmp) / "save")
        if args.screenshot:
            rc |= screenshot(Path(tmp) / "shot", args.screenshot, args.wait)
    return rc


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
